"""Test-suite settings and shared fixtures.

Settings: one torch thread (small networks run fastest on one CPU thread, and tests run side by side) and a
non-interactive matplotlib backend.

Fixtures: ``small_ppo`` (the PPO hyper-parameters of a tiny run) and ``small_model`` (a factory of tiny
:class:`~sb3_mapd.MultiAgentPPO` models on a spread scenario). Tests that need other values override them where they
use them (``{**small_ppo, "n_epochs": 2}``), so that the difference reads in the test.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import matplotlib
import pytest
import torch as th

matplotlib.use("Agg")
th.set_num_threads(1)

#: One rollout of 8 steps on 6a_2c with two env copies (12 agent slots) is one minibatch of 96 rows, trained one epoch.
SMALL_PPO: Mapping[str, int] = MappingProxyType({"n_steps": 8, "batch_size": 96, "n_epochs": 1})


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked ``smax`` need JaxMARL, which the ``dev`` extra (what ``make test`` installs) includes: without it they
    fail with the install command instead of being skipped, so a broken install cannot pass as a green run."""
    if item.get_closest_marker("smax") is not None and importlib.util.find_spec("jaxmarl") is None:
        pytest.fail("JaxMARL is not installed: pip install -e '.[dev]' (or '.[smax]') to run the SMAX tests", pytrace=False)


@pytest.fixture(scope="session")
def small_ppo() -> Mapping[str, int]:
    """PPO hyper-parameters of a tiny run: ``n_steps=8``, ``batch_size=96``, ``n_epochs=1`` (read-only; with one env
    copy of 6a_2c, or another number of slots, pass ``batch_size`` too, or use ``small_model``)."""
    return SMALL_PPO


@pytest.fixture(scope="session")
def small_model(small_ppo: Mapping[str, int]) -> Callable[..., Any]:
    """A factory of tiny models: ``small_model(sharing="nps", scenario="6a_2c", n_envs=2, seed=0, **kwargs)``.

    The batch is one whole rollout (``n_steps`` times the env's slots) unless ``batch_size`` is given; the other
    keyword arguments go to :class:`~sb3_mapd.MultiAgentPPO` (``env_kwargs`` to :func:`~sb3_mapd.make_vec_env`).
    """
    from sb3_mapd import MultiAgentPPO, make_vec_env

    def make(
        sharing: Any = "nps",
        scenario: str = "6a_2c",
        n_envs: int = 2,
        seed: int | None = 0,
        env_kwargs: Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> MultiAgentPPO:
        env = make_vec_env(scenario, n_envs=n_envs, seed=seed, **(env_kwargs or {}))
        n_steps = kwargs.get("n_steps", small_ppo["n_steps"])
        hyperparameters = {**small_ppo, "batch_size": n_steps * env.num_envs, **kwargs}
        return MultiAgentPPO("MultiAgentPolicy", env, sharing=sharing, seed=seed, **hyperparameters)

    return make
