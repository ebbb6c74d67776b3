"""A comparison run killed in the middle continues from its last resume point (sb3_mapd.experiments.resume)."""

import json
from pathlib import Path

import pytest
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd import MADPSCallback
from sb3_mapd.experiments.runs import run_one
from sb3_mapd.experiments.specs import method_slug

#: MADPS on 15a_3c with one update per 750 timesteps, a round every 750 from the start, no wait for movement and no
#: fusion (the rounds go on); 4,500 timesteps, so a resume point every 450 (at the rollout starts 750, 1500, ...).
SPEC = (
    "madps[n_envs=1,batch_size=750,n_epochs=1,round_freq=750,warmup_timesteps=0,backoff=1,min_movement=0,epsilon1=1e-9,"
    "cvae_steps=50]"
)
BUDGET = 4500


class _Kill(BaseCallback):
    """Stand-in for a kill: raises at the first step past ``at`` timesteps."""

    def __init__(self, at: int):
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps > self.at:
            raise KeyboardInterrupt("killed")
        return True


class _Total(BaseCallback):
    """Records the budget SB3 trains toward (what the learning-rate schedule follows) and where training starts."""

    def __init__(self):
        super().__init__()
        self.seen: list[tuple[int, int]] = []

    def _on_training_start(self) -> None:
        self.seen.append((int(self.model.num_timesteps), int(self.model._total_timesteps)))

    def _on_step(self) -> bool:
        return True


def test_a_killed_run_continues_from_its_last_point_with_its_schedule(tmp_path: Path):
    runs = str(tmp_path / "runs")
    with pytest.raises(KeyboardInterrupt):
        run_one(SPEC, "15a_3c", 0, BUDGET, 1, runs, callbacks=[_Kill(2400)], resume=True)
    folder = tmp_path / "runs" / "15a_3c" / run_folder_slug() / "s0" / "resume"
    assert json.loads((folder / "latest.json").read_text())["point"] == "2250"
    assert sorted(p.name for p in folder.iterdir() if p.is_dir()) == ["2250"]  # older points removed
    before = [r.timestep for r in MADPSCallback.load(folder / "2250" / "madps_state.npz").history]
    assert before == [750, 1500, 2250]  # the round due at the point's rollout start ran before it was written
    total = _Total()
    record = run_one(SPEC, "15a_3c", 0, BUDGET, 1, runs, callbacks=[total], resume=True)
    assert total.seen == [(2250, BUDGET)]  # from the point, toward the same budget (the same lr schedule)
    assert record["resumed_at"] == [2250] and record["n_timesteps"] == BUDGET
    assert [row[0] for row in record["curve"]] == [750, 1500, 2250, 3000, 3750, 4500]
    rounds = [r["timestep"] for r in record["madps"]["rounds"]]
    assert rounds[:3] == before and len(rounds) > 3 and rounds[3] > 2250  # the rounds before it kept, then on
    assert not folder.exists()  # the record is whole: no resume point left


def run_folder_slug() -> str:
    return method_slug(SPEC)


def test_a_point_of_another_run_or_a_damaged_one_is_reported_and_the_run_starts_again(tmp_path: Path, capsys):
    runs = str(tmp_path / "runs")
    with pytest.raises(KeyboardInterrupt):
        run_one(SPEC, "15a_3c", 0, BUDGET, 1, runs, callbacks=[_Kill(1600)], resume=True)
    total = _Total()
    record = run_one(SPEC, "15a_3c", 0, 3000, 1, runs, callbacks=[total], resume=True)  # another budget
    assert "is of another run: the run starts again" in capsys.readouterr().err
    assert total.seen == [(0, 3000)] and "resumed_at" not in record
    with pytest.raises(KeyboardInterrupt):
        run_one(SPEC, "15a_3c", 0, BUDGET, 1, runs, callbacks=[_Kill(1600)], resume=True)
    folder = tmp_path / "runs" / "15a_3c" / run_folder_slug() / "s0" / "resume"
    (folder / "latest.json").write_text("{not json")
    capsys.readouterr()
    total = _Total()
    run_one(SPEC, "15a_3c", 0, BUDGET, 1, runs, callbacks=[total], resume=True)
    assert "is damaged" in capsys.readouterr().err and total.seen == [(0, BUDGET)]


def test_without_resume_nothing_is_written_or_read(tmp_path: Path):
    runs = str(tmp_path / "runs")
    with pytest.raises(KeyboardInterrupt):
        run_one(SPEC, "15a_3c", 0, BUDGET, 1, runs, callbacks=[_Kill(2400)])
    assert not (tmp_path / "runs" / "15a_3c" / run_folder_slug() / "s0" / "resume").exists()
