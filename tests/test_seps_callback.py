"""SePSCallback on MultiAgentPPO: clusters set before training, kept afterwards, bad input refused."""

import numpy as np
import pytest
from stable_baselines3 import PPO

from sb3_mapd import MADPSCallback, MultiAgentPPO, SePSCallback, make_vec_env
from sb3_mapd.mapd import CVAEConfig, MAPDConfig
from sb3_mapd.seps import SePSConfig


def test_clusters_are_set_before_training_and_kept_on_later_learn_calls(small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=4, seed=0), sharing="fps", seed=0, **small_ppo)
    callback = SePSCallback(pretrain_steps=100, config={"n_clusters": 2})
    assert callback.clusters is None
    model.learn(200, callback=callback)
    assert callback.clusters.tolist() == [0, 0, 0, 1, 1, 1]  # the two colors: same dynamics, different rewards
    for group in ("shallow", "deep", "critic"):
        assert model.policy.sharing.assignment(group).tolist() == callback.clusters.tolist()
    assert model.num_timesteps == 2 * 8 * 4 * 6  # two rollouts; the pretraining phase is not counted
    model.policy.sharing.divide("deep", 5)
    model.learn(200, callback=callback, reset_num_timesteps=False)
    assert model.policy.sharing.deep.tolist() == [0, 0, 0, 1, 1, 2]  # no second pretraining on later learn() calls


def test_madps_after_seps_starts_from_the_clusters(small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="fps", seed=0, **small_ppo)
    seps = SePSCallback(pretrain_steps=50, config=SePSConfig(n_clusters=2))
    fast = {"window": 8, "n_samples": 64, "config": MAPDConfig(cvae=CVAEConfig(epochs=1))}
    madps = MADPSCallback(epsilon1=1e-6, start="model", round_freq=96, warmup_timesteps=0, backoff=1, mapd_kwargs=fast)
    model.learn(96 * 3, callback=[seps, madps])
    first = madps.history[0]
    # the first round starts from the clusters: agents of one cluster have identical policies (distance 0)
    clusters = seps.clusters
    same = clusters[:, None] == clusters[None, :]
    np.testing.assert_array_equal(first.matrix[same], 0.0)


def test_bad_input_is_refused_before_training(small_ppo):
    with pytest.raises(ValueError, match="pretrain_steps=0: expected a positive integer"):
        SePSCallback(pretrain_steps=0)
    with pytest.raises(ValueError, match="unexpected keyword argument 'clusters'"):
        SePSCallback(config={"clusters": 2})
    with pytest.raises(ValueError, match="K=7 with N=6"):
        one_copy = make_vec_env("6a_2c", n_envs=1)
        MultiAgentPPO("MultiAgentPolicy", one_copy, sharing="fps", **{**small_ppo, "batch_size": 48}).learn(
            96, callback=SePSCallback(config={"n_clusters": 7})
        )
    with pytest.raises(TypeError, match="needs a sb3_mapd.MultiAgentPPO model"):
        PPO("MlpPolicy", make_vec_env("6a_2c", n_envs=1), n_steps=16, batch_size=48).learn(16, callback=SePSCallback())


def test_groups_left_out_keep_the_models_start(small_ppo):
    # the paper's start within SePS's clusters: one shallow copy per cluster, one deep (and critic) copy per agent
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="madps", seed=0, **small_ppo)
    callback = SePSCallback(pretrain_steps=50, config={"n_clusters": 2}, groups=["shallow"])
    model.learn(96, callback=callback)
    sharing = model.policy.sharing
    assert sharing.assignment("shallow").tolist() == callback.clusters.tolist() == [0, 0, 0, 1, 1, 1]
    assert sharing.assignment("deep").tolist() == list(range(6))
    assert sharing.assignment("critic").tolist() == list(range(6))  # the critic follows the deep group
    assert callback.describe()["groups"] == ["shallow"]


def test_the_critic_takes_the_clusters_only_when_it_follows_no_group(small_ppo):
    env = make_vec_env("6a_2c", n_envs=2, seed=0)
    kwargs = {"policy_kwargs": {"critic_follows": None}, "seed": 0, **small_ppo}
    model = MultiAgentPPO("MultiAgentPolicy", env, sharing="nps", **kwargs)
    model.learn(96, callback=SePSCallback(pretrain_steps=50, config={"n_clusters": 2}, groups=("deep", "critic")))
    sharing = model.policy.sharing
    assert sharing.assignment("shallow").tolist() == list(range(6))
    assert sharing.assignment("deep").tolist() == sharing.assignment("critic").tolist() == [0, 0, 0, 1, 1, 1]


@pytest.mark.parametrize(
    "groups, message",
    [
        ("shallow", "groups='shallow': expected a list"),
        ([], r"groups=\[\]: expected a non-empty list"),
        (["shallow", "actor"], r"groups=\['shallow', 'actor'\]: expected a non-empty list of layer group names"),
    ],
)
def test_bad_groups_are_refused_at_construction(groups, message):
    with pytest.raises(ValueError, match=message):
        SePSCallback(groups=groups)


def test_a_critic_listed_without_the_group_it_follows_is_refused_before_training(small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="madps", seed=0, **small_ppo)
    callback = SePSCallback(pretrain_steps=50, config={"n_clusters": 2}, groups=["shallow", "critic"])
    with pytest.raises(ValueError, match="the critic follows the 'deep' group, which groups leaves out"):
        model.learn(96, callback=callback)
    assert callback.clusters is None and model.num_timesteps == 0  # refused before the pretraining phase


def test_save_load_keeps_the_settings_and_the_clusters(tmp_path, small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=2, seed=0), sharing="fps", seed=0, **small_ppo)
    callback = SePSCallback(pretrain_steps=50, config={"n_clusters": 2}, groups=["shallow", "deep"])
    assert SePSCallback.load(callback.save(tmp_path / "fresh")).clusters is None
    model.learn(96, callback=callback)
    loaded = SePSCallback.load(callback.save(tmp_path / "seps"))
    assert loaded.describe() == callback.describe() and loaded.groups == ("shallow", "deep")
    np.testing.assert_array_equal(loaded.clusters, callback.clusters)
    with pytest.raises(ValueError, match="is not a SePSCallback file"):
        np.savez(tmp_path / "other.npz", x=np.zeros(2))
        SePSCallback.load(tmp_path / "other.npz")
