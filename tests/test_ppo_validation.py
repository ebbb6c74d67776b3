"""MultiAgentPPO refuses bad hyper-parameters at construction and stops on non-finite losses, even under python -O."""

import subprocess
import sys

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import VecEnvWrapper

from sb3_mapd import MultiAgentPPO, make_vec_env
from sb3_mapd.ppo import NonFiniteTrainingError


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"batch_size": -4}, "batch_size=-4: expected an integer >= 2"),
        ({"batch_size": 1}, "batch_size=1"),
        ({"batch_size": 4.5}, "batch_size=4.5"),
        ({"n_steps": 0}, "n_steps=0: expected a positive integer"),
        ({"n_steps": True}, "n_steps=True"),
        ({"n_epochs": 0}, "n_epochs=0: expected a positive integer"),
        ({"gamma": 2}, r"gamma=2: expected a finite number in \[0, 1\]"),
        ({"gamma": -1}, "gamma=-1"),
        ({"gamma": float("nan")}, "gamma=nan"),
        ({"gae_lambda": 1.5}, "gae_lambda=1.5"),
        ({"clip_range": -0.2}, "clip_range=-0.2: expected a finite number > 0"),
        ({"clip_range": 0}, "clip_range=0"),
        ({"clip_range_vf": -1.0}, "clip_range_vf=-1.0"),
        ({"learning_rate": -1e-3}, "learning_rate=-0.001: expected a finite number >= 0"),
        ({"learning_rate": float("inf")}, "learning_rate=inf"),
        ({"learning_rate": "fast"}, "learning_rate='fast'"),
        ({"ent_coef": -0.01}, "ent_coef=-0.01: expected a finite number >= 0"),
        ({"vf_coef": float("nan")}, "vf_coef=nan"),
        ({"max_grad_norm": float("nan")}, "max_grad_norm=nan"),
        ({"max_grad_norm": 0}, "max_grad_norm=0"),
        ({"target_kl": -0.1}, "target_kl=-0.1"),
        ({"stats_window_size": 0}, "stats_window_size=0"),
        ({"normalize_advantage": "yes"}, "normalize_advantage='yes'"),
    ],
)
def test_bad_hyperparameters_raise_at_construction(kwargs, message, small_ppo):
    with pytest.raises(ValueError, match=message):
        MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=1), **{**small_ppo, "batch_size": 48, **kwargs})


def test_schedules_and_defaults_are_accepted():
    model = MultiAgentPPO(
        "MultiAgentPolicy", make_vec_env("6a_2c", n_envs=1), learning_rate=lambda p: 1e-3 * p, clip_range=lambda p: 0.2
    )
    assert model.n_steps == 2048 and model.batch_size == 64


@pytest.mark.parametrize("total", [-5, 0, 1.5, True, "100"])
def test_learn_refuses_a_budget_that_is_not_a_positive_integer(total, small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=1), **{**small_ppo, "batch_size": 48})
    with pytest.raises(ValueError, match="total_timesteps="):
        model.learn(total)


def test_a_float_budget_with_an_integer_value_is_accepted(small_ppo):
    model = MultiAgentPPO("MultiAgentPolicy", make_vec_env("6a_2c", n_envs=1), **{**small_ppo, "batch_size": 48})
    model.learn(4.8e1)
    assert model.num_timesteps == 48


@pytest.mark.slow
def test_python_dash_o_still_refuses_a_bad_batch_size():
    code = (
        "from sb3_mapd import MultiAgentPPO, make_vec_env\n"
        "try:\n"
        "    MultiAgentPPO('MultiAgentPolicy', make_vec_env('6a_2c', n_envs=1), batch_size=-4)\n"
        "except ValueError as error:\n"
        "    print('refused:', error)\n"
    )
    result = subprocess.run([sys.executable, "-O", "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert "refused: batch_size=-4" in result.stdout


class ScaledRewards(VecEnvWrapper):
    """Multiplies every reward by a constant."""

    def __init__(self, venv, scale: float):
        super().__init__(venv)
        self.scale = scale

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        return obs, rewards * self.scale, dones, infos


def test_a_non_finite_loss_stops_training_before_the_parameters_change(small_ppo):
    env = ScaledRewards(make_vec_env("6a_2c", n_envs=1), 1e20)
    model = MultiAgentPPO("MultiAgentPolicy", env, n_agents=6, **{**small_ppo, "batch_size": 48})
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    with pytest.raises(NonFiniteTrainingError, match=r"update 1 \(epoch 1\) at 48 timesteps: the value loss is inf"):
        model.learn(48)
    after = model.policy.state_dict()
    assert all(th.equal(before[k], after[k]) for k in before)
    assert np.isfinite(next(iter(after.values())).numpy()).all()
