"""SMAX as a PettingZoo env and as a batched SB3 vector env: API, seeding, dead agents, masks, equivalence, errors.

Compiling a SMAX kernel takes seconds, so the tests share one small configuration (3m, a time limit of 15 steps:
battles under random actions take 13 to 25 steps, so episodes end both ways) and the bigger maps only run PettingZoo's
API test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest

from sb3_mapd import make_vec_env
from sb3_mapd.envs import smax_v0
from sb3_mapd.envs.slots import find_multi_agent_vec_env

SMALL = {"map_name": "3m", "max_steps": 15}
SMALL_VEC = {"max_steps": 15}
UNIT_FEATURES = 10  # per unit in the world state: health, x, y, cooldown, 6 unit-type bits


def masked_random_actions(masks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """:param masks: ``bool [K, A]``
    :return: one uniformly drawn available action per row ``[K]``
    """
    scores = rng.random(masks.shape) * masks  # [K, A], unavailable actions score 0
    return scores.argmax(axis=1)


@pytest.fixture(scope="module")
def small_env() -> smax_v0.SMAXParallelEnv:
    return smax_v0.parallel_env(**SMALL)


# ---------------------------------------------------------------------------------------------- the parallel env


@pytest.mark.slow
@pytest.mark.smax
@pytest.mark.parametrize("map_name", ["3m", "3s5z_vs_3s6z", "6h_vs_8z"])
def test_parallel_api_test_passes_without_warnings(map_name):
    from pettingzoo.test import parallel_api_test

    env = smax_v0.parallel_env(**{**SMALL, "map_name": map_name})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=200)
    messages = [str(w.message) for w in caught if "agent" in str(w.message).lower()]
    assert messages == []
    n_allies, n_enemies = {"3m": (3, 3), "3s5z_vs_3s6z": (8, 9), "6h_vs_8z": (6, 8)}[map_name]
    assert env.possible_agents == [f"ally_{i}" for i in range(n_allies)]
    assert env.action_space("ally_0").n == 5 + n_enemies
    observations, _ = env.reset(seed=0)
    assert all(env.observation_space(agent).contains(obs) for agent, obs in observations.items())
    assert env.state().shape == env.state_space.shape == (12 * (n_allies + n_enemies),)


@pytest.mark.slow
@pytest.mark.smax
def test_aec_envs_pass_the_api_test_and_assert_out_of_range_actions():
    from pettingzoo.test import api_test
    from pettingzoo.utils.wrappers import AssertOutOfBoundsWrapper, OrderEnforcingWrapper

    api_test(smax_v0.env(**SMALL), num_cycles=20)
    assert isinstance(smax_v0.raw_env(**SMALL).unwrapped, smax_v0.SMAXParallelEnv)
    wrapped = smax_v0.env(**SMALL)
    assert isinstance(wrapped, OrderEnforcingWrapper) and isinstance(wrapped.env, AssertOutOfBoundsWrapper)
    wrapped.reset(seed=0)
    with pytest.raises(AssertionError):
        wrapped.step(wrapped.action_space(wrapped.agent_selection).n)  # one past the last action


@pytest.mark.slow
@pytest.mark.smax
def test_unit_types_and_agent_types():
    env = smax_v0.parallel_env(**{**SMALL, "map_name": "3s5z_vs_3s6z"})
    assert env.unit_types.tolist() == [2, 2, 2, 3, 3, 3, 3, 3]
    assert env.unit_type_names == ("stalker",) * 3 + ("zealot",) * 5
    assert env.agent_types.tolist() == [0, 0, 0, 1, 1, 1, 1, 1] and env.agent_types.dtype == np.int64
    _, infos = env.reset(seed=0)
    assert [infos[agent]["agent_type"] for agent in env.agents] == env.agent_types.tolist()
    step_infos = env.step(dict.fromkeys(env.agents, smax_v0.STOP_ACTION))[4]
    assert [step_infos[agent]["agent_type"] for agent in env.agents] == env.agent_types.tolist()
    hydras = smax_v0.parallel_env(map_name="6h_vs_8z")
    assert set(hydras.unit_type_names) == {"hydralisk"} and hydras.agent_types.tolist() == [0] * 6


@pytest.mark.smax
def test_same_seed_same_trajectory_and_episodes_chain(small_env):
    def rollout(env, seed, steps):
        rng = np.random.default_rng(1)
        observations, infos = env.reset(seed=seed)
        trace = [np.stack(list(observations.values()))]
        for _ in range(steps):
            if not env.agents:
                observations, infos = env.reset()  # no seed: continues the seeded key chain
                trace.append(np.stack(list(observations.values())))
                continue
            masks = np.stack([infos[agent]["action_mask"] for agent in env.agents]).astype(bool)
            actions = dict(zip(env.agents, masked_random_actions(masks, rng).tolist()))
            observations, rewards, terminations, _, infos = env.step(actions)
            trace.append(np.stack(list(observations.values())))
            trace.append(np.array([rewards["ally_0"], terminations["ally_0"]]))
        return trace

    other = smax_v0.parallel_env(**SMALL)
    first, second = rollout(small_env, 7, 60), rollout(other, 7, 60)  # 60 steps cross at least two episode ends
    assert len(first) == len(second)
    assert all(np.array_equal(a, b) for a, b in zip(first, second))
    different = rollout(other, 8, 0)
    assert not np.array_equal(first[0], different[0])


@pytest.mark.smax
def test_dead_agents_stay_with_zero_observation_and_only_the_no_op(small_env):
    observations, infos = small_env.reset(seed=3)
    stop = {agent: smax_v0.STOP_ACTION for agent in small_env.agents}  # allies wait: enemies walk up and shoot
    seen_dead = False
    while small_env.agents:
        observations, rewards, terminations, truncations, infos = small_env.step(stop)
        if not small_env.agents:
            break
        health = small_env.state()[: 3 * UNIT_FEATURES].reshape(3, UNIT_FEATURES)[:, 0]  # [N] allies first
        dead = np.flatnonzero(health == 0.0)
        alive = np.flatnonzero(health > 0.0)
        assert small_env.agents == small_env.possible_agents  # nobody leaves before the episode ends
        assert not any(terminations.values()) and not any(truncations.values())
        assert len(set(rewards.values())) == 1  # the team reward
        only_stop = np.zeros(small_env.n_actions, dtype=np.int8)
        only_stop[smax_v0.STOP_ACTION] = 1
        for i in dead:
            agent = f"ally_{i}"
            assert np.array_equal(infos[agent]["action_mask"], only_stop)
            assert not observations[agent].any()
            assert not small_env.action_masks()[i, : smax_v0.STOP_ACTION].any()
        for i in alive:
            assert observations[f"ally_{i}"].any() and infos[f"ally_{i}"]["action_mask"][:4].all()
        seen_dead |= dead.size > 0 and alive.size > 0
    assert seen_dead
    assert all(terminations.values())  # lost the battle: terminated, not truncated
    assert not any(info["won"] for info in infos.values())


@pytest.mark.smax
def test_mask_shape_and_dtype(small_env):
    observations, infos = small_env.reset(seed=0)
    n_actions = 5 + 3
    for agent in small_env.agents:
        mask = infos[agent]["action_mask"]
        assert mask.dtype == np.int8 and mask.shape == (n_actions,) and mask[smax_v0.STOP_ACTION] == 1
        assert observations[agent].dtype == np.float32 and observations[agent].shape == (small_env.obs_dim,)
    assert small_env.action_masks().dtype == np.bool_ and small_env.action_masks().shape == (3, n_actions)
    assert np.array_equal(small_env.action_masks(), np.stack([infos[a]["action_mask"] for a in small_env.agents]) == 1)


def play(env, seed, policy):
    """:return: steps, and the last rewards, terminations, truncations and infos of one episode"""
    _, infos = env.reset(seed=seed)
    steps, rng = 0, np.random.default_rng(seed)
    while env.agents:
        masks = np.stack([infos[agent]["action_mask"] for agent in env.agents]).astype(bool)  # [N, A]
        if policy == "focus_fire":  # attack the first enemy in range, else move towards +x (action 1), else stop
            attack = masks[:, 5:].argmax(axis=1) + 5
            actions = np.where(masks[:, 5:].any(axis=1), attack, np.where(masks[:, 1], 1, smax_v0.STOP_ACTION))
        else:
            actions = masked_random_actions(masks, rng)
        rewards, terminations, truncations, infos = env.step(dict(zip(env.agents, actions.tolist())))[1:]
        steps += 1
    return steps, rewards, terminations, truncations, infos


@pytest.mark.smax
def test_won_battles_terminate_with_the_bonus_and_the_time_limit_truncates(small_env):
    outcomes = [play(small_env, seed, "focus_fire") for seed in range(4)]
    won = [o for o in outcomes if o[4]["ally_0"]["won"]]
    assert won, "focus fire wins some battles on 3m"
    for _, rewards, terminations, truncations, infos in won:
        assert all(terminations.values()) and not any(truncations.values())
        assert all(info["won"] for info in infos.values()) and min(rewards.values()) > 1.0  # +1 for the win
    # SMAX counts the limit before the step: an undecided battle is truncated after max_steps + 1 steps
    random_play = [play(small_env, seed, "random") for seed in range(8)]
    truncated = [o for o in random_play if all(o[3].values())]
    assert truncated and all(o[0] == SMALL["max_steps"] + 1 for o in truncated)
    assert all(not any(o[2].values()) for o in truncated)
    assert all(o[0] <= SMALL["max_steps"] + 1 for o in random_play)
    with pytest.raises(ValueError, match="call reset"):
        small_env.step(dict.fromkeys(small_env.possible_agents, 0))


@pytest.mark.smax
def test_bad_actions_name_the_agent(small_env):
    small_env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action 8 for ally_1: expected an integer in \[0, 7\]"):
        small_env.step({"ally_0": 0, "ally_1": 8, "ally_2": 0})
    with pytest.raises(ValueError, match=r"missing actions for agents \['ally_2'\]"):
        small_env.step({"ally_0": 0, "ally_1": 0})
    with pytest.raises(ValueError, match="invalid action 1.5 for ally_0"):
        small_env.step({"ally_0": 1.5, "ally_1": 0, "ally_2": 0})


# ---------------------------------------------------------------------------------------------- the vector envs


@pytest.mark.slow
@pytest.mark.smax
def test_batched_env_matches_supersuit_across_episode_ends():
    n_envs = 3
    batched = make_vec_env("smax:3m", n_envs=n_envs, seed=11, monitor=False, **SMALL_VEC)
    supersuit = make_vec_env("smax:3m", n_envs=n_envs, seed=11, monitor=False, backend="supersuit", **SMALL_VEC)
    assert type(batched).__name__ == "SMAXVecEnv" and type(supersuit).__name__ == "MultiAgentVecEnv"
    assert batched.num_envs == supersuit.num_envs == 9
    assert np.array_equal(batched.reset(), supersuit.reset())
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(60):
        masks = batched.get_action_masks()  # [S, A]
        assert masks.dtype == np.bool_ and masks.shape == (9, 8)
        assert np.array_equal(masks, supersuit.get_action_masks())
        assert np.array_equal(batched.get_states(), supersuit.get_states())  # [S, W]
        actions = masked_random_actions(masks, rng)
        obs_b, rewards_b, dones_b, infos_b = batched.step(actions)
        obs_s, rewards_s, dones_s, infos_s = supersuit.step(actions)
        assert np.array_equal(obs_b, obs_s) and obs_b.dtype == obs_s.dtype == np.float32
        assert np.array_equal(rewards_b, rewards_s) and rewards_b.dtype == rewards_s.dtype == np.float32
        assert np.array_equal(dones_b, dones_s) and dones_b.dtype == dones_s.dtype == np.bool_
        for slot in np.flatnonzero(dones_b):
            assert np.array_equal(infos_b[slot]["terminal_observation"], infos_s[slot]["terminal_observation"])
            assert np.array_equal(infos_b[slot]["terminal_state"], infos_s[slot]["terminal_state"])
            assert infos_b[slot]["TimeLimit.truncated"] is infos_s[slot]["TimeLimit.truncated"]
            assert infos_b[slot]["won"] is infos_s[slot]["won"]
            ends["truncated" if infos_b[slot]["TimeLimit.truncated"] else "terminated"] += 1
        assert not any("terminal_observation" in infos_b[slot] for slot in np.flatnonzero(~dones_b))
    assert ends["terminated"] > 0 and ends["truncated"] > 0  # both kinds of episode end were crossed
    slots = [0, 4]
    assert np.array_equal(np.stack(batched.env_method("state", indices=slots)), supersuit.env_method("state", indices=slots))
    assert np.array_equal(
        np.stack(batched.env_method("action_masks", indices=slots)),
        np.stack(supersuit.env_method("action_masks", indices=slots)),
    )


@pytest.mark.smax
def test_batched_env_seeding_layout_and_attributes():
    venv = make_vec_env("smax:3m", n_envs=3, seed=2, **SMALL_VEC)
    first = venv.reset()  # [S, D]
    again = make_vec_env("smax:3m", n_envs=3, seed=2, **SMALL_VEC).reset()
    assert np.array_equal(first, again)
    per_copy = first.reshape(3, 3, -1)
    assert not np.array_equal(per_copy[0], per_copy[1])
    inner = find_multi_agent_vec_env(venv)
    assert inner is not None and inner.n_agents == 3 and inner.n_copies == 3
    assert inner.agent_ids.tolist() == [0, 1, 2] * 3 and inner.copy_ids.tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert venv.get_attr("agent_types", indices=[0])[0].tolist() == [0, 0, 0]
    assert venv.get_attr("map_name") == ["3m"] * 9
    unseeded = make_vec_env("smax:3m", n_envs=3, **SMALL_VEC).reset().reshape(3, 3, -1)
    assert not np.array_equal(unseeded[0], unseeded[1])
    with pytest.raises(ValueError, match=r"action 9 in slot 4: expected an integer in \[0, 7\]"):
        venv.step(np.array([0, 0, 0, 0, 9, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="expected 9 integers, one per slot"):
        venv.step(np.zeros(4, dtype=np.int64))
    with pytest.raises(NotImplementedError, match="supports 'action_masks' and 'state'"):
        venv.env_method("render")


@pytest.mark.slow
@pytest.mark.smax
def test_maskable_ppo_learns_on_both_vector_envs():
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported

    for backend in ("jax", "supersuit"):
        venv = make_vec_env("smax:3m", n_envs=3, seed=0, backend=backend, **SMALL_VEC)
        venv.reset()
        assert is_masking_supported(venv)
        assert get_action_masks(venv).shape == (9, 8)
        model = MaskablePPO("MlpPolicy", venv, n_steps=16, batch_size=48, n_epochs=1, seed=0)
        model.learn(200)
        assert model.num_timesteps >= 200


# ---------------------------------------------------------------------------------------------- argument errors


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: smax_v0.parallel_env(map_name="3z"), r"unknown SMAX map '3z': expected one of 3m, 2s3z, .*6h_vs_8z"),
        (lambda: make_vec_env("smax:4m"), "unknown SMAX map '4m'"),
        (lambda: make_vec_env("smax:smacv2_5_units"), "draw unit types per episode"),
        (lambda: smax_v0.parallel_env(map_name="3m", max_steps=0), "max_steps=0: expected a positive integer"),
        (lambda: smax_v0.parallel_env(map_name="3m", observation_type="pixels"), "observation_type='pixels'"),
        (lambda: smax_v0.parallel_env(map_name="3m", render_mode="human"), "render_mode='human'"),
        (lambda: make_vec_env("smax:3m", backend="gpu"), "backend='gpu': expected one of auto, supersuit, jax"),
        (lambda: make_vec_env("6a_2c", backend="jax"), "backend='jax' needs a SMAX env name smax:<map>"),
        (lambda: make_vec_env("smax:3m", num_cpus=2), "num_cpus=2: the batched SMAX env"),
        (lambda: make_vec_env("smax:3m", n_envs=0), "n_envs=0"),
    ],
)
def test_bad_arguments_raise_before_jax_is_needed(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def run_python(code: str, **env: str) -> dict:
    """Run ``code`` in a fresh interpreter (the thread settings apply before JAX is imported) and parse its last line."""
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env={**os.environ, **env}, check=False
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_missing_extra_names_the_install_command_and_map_errors_need_no_jax():
    import sb3_mapd

    # smax_v0 alone: its packages are stubbed, so that neither torch nor JAX is imported on the way
    code = f"""
import json, sys, types
for name, folder in (("sb3_mapd", {sb3_mapd.__path__[0]!r}), ("sb3_mapd.envs", {sb3_mapd.__path__[0] + "/envs"!r})):
    package = types.ModuleType(name)
    package.__path__ = [folder]
    sys.modules[name] = package
sys.modules["jaxmarl"] = None  # as if the smax extra were not installed
from sb3_mapd.envs import smax_v0
out = {{}}
try:
    smax_v0.parallel_env(map_name="nope")
except ValueError as error:
    out["bad_map"] = str(error)
out["jax_imported"] = "jax" in sys.modules
try:
    smax_v0.parallel_env(map_name="3m")
except ImportError as error:
    out["missing"] = str(error)
print(json.dumps(out))
"""
    out = run_python(code)
    assert "unknown SMAX map 'nope'" in out["bad_map"] and "3s5z_vs_3s6z" in out["bad_map"]
    assert out["jax_imported"] is False
    assert out["missing"].endswith("pip install sb3_mapd[smax]") and "\n" not in out["missing"]


def test_xla_flags_and_thread_variable_are_defaults_the_user_overrides(monkeypatch):
    from sb3_mapd.envs import jax_runtime

    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert jax_runtime._add_xla_flags() == "--xla_cpu_enable_fast_math=false --xla_cpu_multi_thread_eigen=false"
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
    assert jax_runtime._add_xla_flags() == "--xla_cpu_multi_thread_eigen=true"
    monkeypatch.delenv(jax_runtime.THREADS_VARIABLE, raising=False)
    assert jax_runtime.requested_threads() == 1
    monkeypatch.setenv(jax_runtime.THREADS_VARIABLE, "0")
    assert jax_runtime.requested_threads() == 0
    monkeypatch.setenv(jax_runtime.THREADS_VARIABLE, "two")
    with pytest.raises(ValueError, match="SB3_MAPD_JAX_THREADS='two': expected a non-negative integer"):
        jax_runtime.requested_threads()


@pytest.mark.smax
@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="the thread cap needs os.sched_setaffinity")
def test_first_jax_import_applies_the_settings():
    from sb3_mapd.envs import jax_runtime

    # the module alone, without the sb3_mapd package (whose import brings torch): a fresh interpreter starts faster
    code = f"""
import importlib.util, json, os
spec = importlib.util.spec_from_file_location("jax_runtime", {jax_runtime.__file__!r})
jax_runtime = importlib.util.module_from_spec(spec)
spec.loader.exec_module(jax_runtime)
jax = jax_runtime.configure_jax()
jax.numpy.ones(3).block_until_ready()
settings = jax_runtime.jax_thread_settings()
print(json.dumps({{**settings, "env": os.environ["XLA_FLAGS"], "affinity": len(os.sched_getaffinity(0))}}))
"""
    out = run_python(code, XLA_FLAGS="--xla_cpu_enable_fast_math=false")
    assert out["xla_flags"] == out["env"] == "--xla_cpu_enable_fast_math=false --xla_cpu_multi_thread_eigen=false"
    assert out["threads"] == 1
    assert out["thread_cap_applied"] is (len(os.sched_getaffinity(0)) > 1)
    assert out["affinity"] == len(os.sched_getaffinity(0))  # the main thread got its CPUs back


def test_envs_without_masks_say_so():
    venv = make_vec_env("6a_2c", n_envs=1, seed=0, monitor=False)
    assert not venv.has_attr("action_masks")
    with pytest.raises(RuntimeError, match="before reset"):
        venv.get_action_masks()
    venv.reset()
    with pytest.raises(ValueError, match="reports no infos\\['action_mask'\\]"):
        venv.get_action_masks()
