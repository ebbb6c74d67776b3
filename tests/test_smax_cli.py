"""SMAX maps through the command line: train, measure and compare on ``smax:3m``, the win rate, and the errors.

Compiling a SMAX kernel takes seconds per batch size, so the tests in this process share one configuration (3m with a
time limit of 30 steps, 2 copies): battles on 3m are decided within it. ``compare`` runs in worker processes with the
zoo config's time limit.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sb3_mapd import make_vec_env
from sb3_mapd.cli import main
from sb3_mapd.commands import train as train_command
from sb3_mapd.experiments.evaluation import evaluate_multi_agent

MAP = "smax:3m"
N_ENVS = 2
MAX_STEPS = 30
ENV_KWARGS = ["--env-kwargs", f"max_steps:{MAX_STEPS}"]
TINY_TRAIN = ["--n-timesteps", "300", "--eval-episodes", "2", "--no-progress-bar", "--tensorboard-log", ""]
TINY_PARAMS = ["--params", f"n_envs:{N_ENVS}", "n_steps:50", "batch_size:300", "n_epochs:1"]
TINY_METHODS = [
    f"nps[n_envs={N_ENVS},n_steps=50,batch_size=300,n_epochs=1]",
    f"fps[n_envs={N_ENVS},n_steps=50,batch_size=300,n_epochs=1]",
]


class AttackLast:
    """A scripted policy: every agent takes its highest available action (an attack when an enemy is in range)."""

    use_masking = True

    def predict(self, obs: np.ndarray, deterministic: bool = True, action_masks: np.ndarray | None = None):
        assert action_masks is not None, "evaluate_multi_agent must act under the env's masks"
        n_actions = action_masks.shape[1]
        return n_actions - 1 - np.argmax(action_masks[:, ::-1], axis=1), None  # [S]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """``sb3-mapd train --algo nps --env smax:3m`` at a tiny budget, with the env options it passed on."""
    root = tmp_path_factory.mktemp("smax_train")
    built: list[dict] = []

    def recording_make_vec_env(env, **kwargs):
        built.append({"env": env, **kwargs})
        return make_vec_env(env, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(train_command, "make_vec_env", recording_make_vec_env)
        code = main(
            ["train", "--algo", "nps", "--env", MAP, "--log-folder", str(root), *TINY_TRAIN, *TINY_PARAMS, *ENV_KWARGS]
        )
    return {"code": code, "root": root, "built": built}


@pytest.mark.slow
@pytest.mark.smax
def test_train_saves_the_model_and_a_summary_with_the_win_rate(trained, capsys):
    assert trained["code"] == 0
    run_dir = trained["root"] / "nps" / "smax_3m_s0"  # the map's ':' is not written into folder names
    assert (run_dir / "model.zip").is_file()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env"] == MAP and summary["env_kwargs"] == {"max_steps": MAX_STEPS}
    assert summary["n_timesteps"] >= 300 and summary["sharing"]["shallow"] == [0, 1, 2]
    assert summary["eval_episodes"] == 2 and 0.0 <= summary["win_rate"] <= 1.0
    # the training env and the evaluation env were both built with --env-kwargs
    assert [b["env"] for b in trained["built"]] == [MAP, MAP]
    assert all(b["max_steps"] == MAX_STEPS and b["n_envs"] == N_ENVS for b in trained["built"])


@pytest.mark.slow
@pytest.mark.smax
def test_measure_a_model_trained_on_smax(trained, tmp_path, capsys):
    model = trained["root"] / "nps" / "smax_3m_s0" / "model.zip"
    out = tmp_path / "distances.png"
    argv = ["measure", str(model), "--env", MAP, "--steps", "10", "--n-envs", str(N_ENVS), "--out", str(out), *ENV_KWARGS]
    assert main(argv) == 0
    assert out.is_file() and (tmp_path / "distances_dendrogram.png").is_file()
    matrix = np.load(tmp_path / "distances.npz")["matrix"]
    assert matrix.shape == (3, 3) and np.allclose(np.diag(matrix), 0.0)
    printed = capsys.readouterr().out
    assert f"MAPD of 3 agents on {MAP}: {10 * N_ENVS * 3} pooled observations" in printed


@pytest.mark.slow
@pytest.mark.smax
def test_the_evaluation_win_rate_counts_the_won_episodes():
    env = make_vec_env(MAP, n_envs=N_ENVS, seed=0, max_steps=MAX_STEPS)
    result = evaluate_multi_agent(AttackLast(), env, n_episodes=12)
    assert result.episode_wins is not None and result.episode_wins.shape == (12,)
    # a won battle pays the bonus of 1 on top of the enemy's whole health (1); a lost or timed-out one at most 1
    np.testing.assert_array_equal(result.episode_wins, result.episode_returns.mean(axis=1) > 1.5)
    assert 0.0 < result.win_rate < 1.0  # this seed and policy win some battles and lose others
    assert result.win_rate == pytest.approx(result.episode_wins.mean())


def test_colored_spread_evaluations_report_no_win_rate():
    env = make_vec_env("6a_2c", n_envs=1, seed=0, max_cycles=5)

    class Still:
        def predict(self, obs, deterministic=True):
            return np.zeros(len(obs), dtype=np.int64), None

    result = evaluate_multi_agent(Still(), env, n_episodes=2)
    assert result.episode_wins is None and result.win_rate is None


@pytest.mark.slow
@pytest.mark.smax
def test_compare_two_methods_on_smax_records_the_win_rate(tmp_path):
    out, runs = tmp_path / "out", tmp_path / "runs"
    argv = ["compare", "--env", MAP, "--methods", *TINY_METHODS, "--seeds", "1", "--n-timesteps", "300"]
    assert main([*argv, "--eval-episodes", "2", "--jobs", "2", "--out", str(out), "--runs", str(runs)]) == 0
    records = [json.loads(path.read_text()) for path in sorted((out / "runs").glob("*_s0.json"))]
    assert sorted(r["method"] for r in records) == sorted(TINY_METHODS)
    assert all(r["scenario"] == MAP and 0.0 <= r["win_rate"] <= 1.0 and r["eval_episodes"] == 2 for r in records)
    assert all(r["agent_types"] == [0, 0, 0] for r in records)
    assert (runs / "smax_3m").is_dir()
    table = (out / "results.md").read_text()
    assert "win rate ± 95% CI |" in table and all(f"| {method} |" in table for method in TINY_METHODS)
    if any(r.get("win_curve") for r in records):  # episodes finished during training: their win rate is plotted
        assert (out / "win_rate_curves.png").is_file()
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [row["win_rate_per_seed"] for row in rows] == [
        [r["win_rate"]] for r in sorted(records, key=lambda r: TINY_METHODS.index(r["method"]))
    ]
    marl_eval = json.loads((out / "marl_eval.json").read_text())
    assert list(marl_eval) == ["smax"] and set(marl_eval["smax"]["3m"]) == set(TINY_METHODS)
    assert all("win_rate" in run["absolute_metrics"] for runs_ in marl_eval["smax"]["3m"].values() for run in runs_.values())


def test_the_return_monitor_records_the_training_win_rate_of_finished_episodes():
    from sb3_mapd.experiments.runs import ReturnMonitor

    monitor = ReturnMonitor()
    won, lost, running = {"episode": {"r": 1.0}, "won": True}, {"episode": {"r": 0.0}, "won": False}, {"won": False}
    monitor.locals = {"infos": [won, lost, running, won]}  # the running slot's episode has not ended: not counted
    monitor._on_step()
    monitor.num_timesteps = 40
    monitor._on_rollout_end()
    monitor.locals = {"infos": [{"episode": {"r": 2.0}}]}  # colored spread: no "won", no win rate
    monitor._on_step()
    monitor.num_timesteps = 80
    monitor._on_rollout_end()
    assert monitor.win_rows == [(40, 2 / 3, 3)]
    assert [row[2:] for row in monitor.rows] == [(2 / 3, 3), (2.0, 1)]


def test_colored_spread_tables_and_records_carry_no_win_rate():
    from sb3_mapd.experiments import load_records
    from sb3_mapd.experiments.marl_eval import to_marl_eval
    from sb3_mapd.experiments.report import scenario_markdown, scenario_rows

    records = load_records(Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "sharing" / "15a_3c")
    assert records and not any("win_rate" in r for r in records)
    rows = scenario_rows(records, ["nps", "fps", "madps"])
    assert not any(key.startswith("win_rate") for row in rows for key in row)
    assert "win rate" not in scenario_markdown(rows, "madps")
    assert list(to_marl_eval({"15a_3c": records})) == ["colored_spread"]


def test_a_missing_smax_extra_gives_the_install_command_in_one_line(tmp_path):
    code = f"""
import contextlib, io, json, sys
sys.modules["jaxmarl"] = None  # as if the smax extra were not installed
from sb3_mapd.cli import main
out = []
for argv in (["train", "--env", "smax:3m", "--log-folder", {str(tmp_path)!r}],
             ["measure", "model.zip", "--env", "smax:3m", "--out", {str(tmp_path / "d.png")!r}],
             ["compare", "--env", "smax:3m", "--methods", "nps", "--out", {str(tmp_path / "cmp")!r},
              "--runs", {str(tmp_path / "runs")!r}]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(argv)
    out.append([status, err.getvalue()])
print(json.dumps(out))
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    for (status, err), command in zip(json.loads(result.stdout.strip().splitlines()[-1]), ("train", "measure", "compare")):
        assert status == 2 and err.count("\n") == 1, err
        assert err.startswith(f"sb3-mapd {command}: error:") and err.strip().endswith("pip install sb3_mapd[smax]"), err
    assert not list(tmp_path.rglob("model.zip"))


def test_smax_rows_carry_the_win_rate_iqm_and_madps_probability_of_a_higher_win_rate():
    from sb3_mapd.experiments import load_records
    from sb3_mapd.experiments.report import scenario_markdown, scenario_rows

    records = load_records(Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "smax_sharing" / "smax_3m")
    rows = {row["method"]: row for row in scenario_rows(records, ["nps", "madps"])}
    for row in rows.values():
        low, high = row["win_rate_iqm_ci95"]
        assert 0 <= low <= row["win_rate_iqm"] <= high <= 1
        assert "training_win_rate_at" not in row  # 500k env steps: no milestone reached
    p, p_low, p_high = rows["nps"]["focus_win_rate_improvement"]
    assert 0 <= p_low <= p <= p_high <= 1 and "focus_win_rate_improvement" not in rows["madps"]
    assert "win-rate IQM [95% CI]" in scenario_markdown(list(rows.values()), "madps")


def test_the_training_win_rate_at_a_milestone_is_that_of_the_episodes_just_before_it():
    from sb3_mapd.experiments.report import training_win_rate_at

    # 5 agents: agent-steps / 5 = env steps; rows (agent-steps, win rate, episodes)
    rows = [[4_700_000, 0.0, 10], [4_800_000, 0.5, 10], [4_900_000, 1.0, 30], [5_000_000, 0.8, 10], [5_100_000, 0.0, 9]]
    record = {"win_curve": rows, "n_agents": 5, "n_timesteps": 5_100_000}
    assert training_win_rate_at(record, 1_000_000) == (0.5 * 10 + 1.0 * 30 + 0.8 * 10) / 50  # (950k, 1M] env steps
    assert training_win_rate_at({**record, "n_timesteps": 4_999_999}, 1_000_000) is None  # not reached
    assert training_win_rate_at({**record, "win_curve": []}, 1_000_000) is None


def test_the_final_sharing_is_reported_by_agent_type():
    from sb3_mapd.experiments.report import structure_by_type, structure_markdown

    record = {
        "method": "madps",
        "seed": 0,
        "agent_types": [0, 0, 1, 1, 1],
        "assignment": {"shallow": [2, 2, 2, 0, 0], "deep": [0, 1, 2, 2, 4]},
    }
    assert structure_by_type(record) == {"shallow": ["2×t0 + 1×t1", "2×t1"], "deep": ["1×t0", "1×t0", "2×t1", "1×t1"]}
    table = structure_markdown([record, {**record, "method": "fps"}], ["fps", "madps"])
    assert "| madps | 0 | 2×t0 + 1×t1; 2×t1 | 1×t0; 1×t0; 2×t1; 1×t1 |" in table and "| fps |" not in table
    assert structure_markdown([{**record, "method": "nps"}], ["nps"]) == ""
