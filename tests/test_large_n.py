"""The large-N path at N = 120: MAPD, one MADPS round and save/load stay fast and correct."""

import time

import numpy as np
import pytest
import torch as th

from sb3_mapd import MADPSCallback, MultiAgentPPO, make_vec_env
from sb3_mapd.mapd import CVAEConfig, MAPDConfig


@pytest.mark.slow
def test_mapd_one_madps_round_and_save_load_at_120_agents(tmp_path):
    env = make_vec_env("120a_6c", n_envs=1, seed=0)
    model = MultiAgentPPO(
        "MultiAgentPolicy", env, sharing="nps", init="different", n_steps=8, batch_size=960, n_epochs=1, seed=0
    )
    mapd = {"window": 8, "n_samples": 500, "config": MAPDConfig(cvae=CVAEConfig(steps=300))}
    # every pair fuses: the rule's worst case
    callback = MADPSCallback(
        epsilon1=1e9, start="model", round_freq=960, warmup_timesteps=0, backoff=1, min_movement=0, mapd_kwargs=mapd
    )
    start = time.perf_counter()
    model.learn(960 * 2, callback=callback)
    assert time.perf_counter() - start < 120
    assert len(callback.history) == 1
    record = callback.history[0]
    assert record.matrix.shape == (120, 120) and np.all(np.diag(record.matrix) == 0)
    assert np.array_equal(record.matrix, record.matrix.T) and np.isfinite(record.matrix).all()
    assert model.policy.sharing.n_copies("shallow") < 120  # the round fused copies
    model.save(tmp_path / "model.zip")
    loaded = MultiAgentPPO.load(tmp_path / "model.zip")
    np.testing.assert_array_equal(loaded.policy.sharing.shallow, model.policy.sharing.shallow)
    obs = np.asarray(env.reset())
    with th.no_grad():
        np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_a_large_heatmap_is_ordered_by_color_with_one_tick_per_color():
    from sb3_mapd.mapd.plots import heatmap_order, plot_distance_heatmap

    rng = np.random.default_rng(0)
    colors = rng.permutation(np.repeat(np.arange(4), 25))  # [100], colors mixed up in agent order
    d = np.where(colors[:, None] == colors[None, :], 0.5, 2.5) + 0.1 * rng.random((100, 100))
    d = (d + d.T) / 2
    np.fill_diagonal(d, 0)
    order = heatmap_order(d, colors)
    assert sorted(order.tolist()) == list(range(100)) and np.all(np.diff(colors[order]) >= 0)
    figure = plot_distance_heatmap(d, types=colors)
    axis = figure.axes[0]
    assert [t.get_text() for t in axis.get_xticklabels()] == ["0 (25)", "1 (25)", "2 (25)", "3 (25)"]
    assert figure.get_size_inches()[0] <= 8
