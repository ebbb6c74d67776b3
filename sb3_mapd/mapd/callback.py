"""``MAPDCallback``: measure the policy distances of a :class:`~sb3_mapd.MultiAgentPPO` while it trains.

**Data.** The callback keeps a ring buffer of the last ``window`` env steps of every slot, filled in ``_on_step``
from the rollout loop: the observation every slot acted on at step ``t`` (the model's ``_last_obs``, i.e. what the
policy saw, normalised if a ``VecNormalize`` is used) and, in customized mode, the customized feature ``c^{t+1}``
read from the ``infos`` of that step. Pairs whose step ended the episode are marked invalid: SuperSuit resets a copy
inside ``step``, so its ``infos`` then describe the first state of the next episode. On an env with action masks the
window also keeps the mask the env reported with each observation (the rollout loop's ``action_masks``), and every
agent's policy features on a pooled observation are its masked action probabilities under that observation's mask
(unavailable actions at exactly 0, the rest renormalised). The ring buffer (rather than
the rollout buffer at ``_on_rollout_end``) lets the window span several rollouts, e.g. 100 steps with
``n_steps = 50``. Observations in the window may come from older policies; distances are always computed with the
current one.

**Measurement.** At the end of the first rollout after every ``measure_freq`` timesteps (SB3's ``num_timesteps``; by
default 100,000 steps of every agent, i.e. 100,000 × N timesteps, see :mod:`sb3_mapd.common.schedule`), the pooled set
``O'`` (every slot's observations in the window, a seeded random subset of ``n_samples`` of them) is fed to every
agent's policy, one CVAE is fitted and the ``N × N`` matrix computed (:func:`~sb3_mapd.mapd.measure_policy_distance`);
in customized mode the CVAE learns ``(π_i(a|o_i^t), o_i^t) → c_i^{t+1}`` on each slot's own pairs of the window
(:func:`~sb3_mapd.mapd.measure_customized_distance`). The callback only measures; it never changes the sharing.

**Outputs.** ``mapd/mean_distance``, ``mapd/same_type_mean`` and ``mapd/cross_type_mean`` (when the env exposes
``agent_types``), ``mapd/seconds``, optional per-pair scalars, and a heatmap figure for TensorBoard; the list
:attr:`MAPDCallback.history`, and :attr:`MAPDCallback.latest` / :attr:`MAPDCallback.latest_timestep` for other
callbacks.

**Persistence.** :meth:`MAPDCallback.save` writes the settings, the schedule, the window and the history to one
``.npz`` (no pickles; a CSV of the history beside it) and :meth:`MAPDCallback.load` builds the callback that goes on
from it, e.g. after ``MultiAgentPPO.load`` and ``learn(..., reset_num_timesteps=False)``.

**Driven by another callback.** :class:`sb3_mapd.MADPSCallback` forwards SB3's hooks to the MAPD callback it
measures with. A step is recorded once whoever forwards it (the window keeps the timestep of its last row), so a
MAPD callback given to MADPS may also be listed in ``learn``'s callbacks, in any place.
"""

from __future__ import annotations

import csv
import inspect
import io
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Figure, TensorBoardOutputFormat

from sb3_mapd.common.files import StateFileError, array_entry, atomic_savez, atomic_write_text, int_entry, json_entry, read_npz
from sb3_mapd.common.schedule import per_agent_timesteps
from sb3_mapd.common.validation import checked_int
from sb3_mapd.mapd.customized import FeatureFn, InfoFeature
from sb3_mapd.mapd.cvae import CVAEConfig
from sb3_mapd.mapd.measure import MAPDConfig, MAPDResult
from sb3_mapd.mapd.plots import plot_distance_heatmap
from sb3_mapd.mapd.policy_features import own_agent_features
from sb3_mapd.mapd.tensors import as_tensor
from sb3_mapd.mapd.window import Window, measure_window
from sb3_mapd.ppo import MultiAgentPPO

#: Default measurement interval in steps of every agent (``measure_freq=None`` is this × N timesteps), of the order of
#: the paper's MADPS round (2000 A2C updates of 8 × 5 env steps = 80,000 env steps): 1.5M timesteps at N = 15. A
#: measurement then costs a few percent of the training time; a much shorter interval would spend more time measuring
#: than training.
DEFAULT_MEASURE_STEPS_PER_AGENT = 100_000
#: Default window: the last 100 env steps of every slot (the paper's "100 steps of data").
DEFAULT_WINDOW = 100
#: Default number of pooled observations ``|O'|`` per measurement (a seeded random subset of the window).
DEFAULT_N_SAMPLES = 500

#: Output formats that cannot show figures.
FIGURE_EXCLUDE = ("stdout", "log", "json", "csv")

FeaturesFn = Callable[[np.ndarray], Any]


@dataclass
class MAPDRecord:
    """One measurement of the callback.

    :param timestep: the model's ``num_timesteps`` (agent-steps) at the measurement
    :param matrix: distances ``[N, N]``
    :param mean_distance: mean over ordered pairs ``i ≠ j``
    :param same_type_mean: mean over pairs ``i ≠ j`` of the same type (NaN without types or such pairs)
    :param cross_type_mean: mean over pairs of different types (NaN without types or such pairs)
    :param seconds: wall time of the measurement
    """

    timestep: int
    matrix: np.ndarray
    mean_distance: float
    same_type_mean: float = float("nan")
    cross_type_mean: float = float("nan")
    seconds: float = 0.0


def type_pair_statistics(matrix: np.ndarray, types: np.ndarray | None) -> dict[str, float | None]:
    """Same-type mean / max and cross-type min / mean of a distance matrix (``None`` without types or such pairs).

    :param matrix: distances ``[N, N]``
    :param types: type of each agent ``[N]``, or ``None``
    :return: ``{"same_mean", "same_max", "cross_min", "cross_mean"}``
    """
    if types is None:
        return {"same_mean": None, "same_max": None, "cross_min": None, "cross_mean": None}
    types = np.asarray(types)
    same = types[:, None] == types[None, :]  # [N, N]
    within, across = matrix[same & ~np.eye(len(types), dtype=bool)], matrix[~same]
    return {
        "same_mean": float(within.mean()) if within.size else None,
        "same_max": float(within.max()) if within.size else None,
        "cross_min": float(across.min()) if across.size else None,
        "cross_mean": float(across.mean()) if across.size else None,
    }


def type_means(matrix: np.ndarray, types: np.ndarray | None) -> tuple[float, float]:
    """Mean distance over same-type and over cross-type pairs.

    :param matrix: distances ``[N, N]``
    :param types: type of each agent ``[N]``, or ``None``
    :return: ``(same_type_mean, cross_type_mean)``; NaN where there is no such pair
    """
    stats = type_pair_statistics(matrix, types)
    return tuple(float("nan") if stats[key] is None else stats[key] for key in ("same_mean", "cross_mean"))


class MAPDCallback(BaseCallback):
    """Measure the ``N × N`` multi-agent policy distance matrix periodically during training.

    :param measure_freq: measure at the end of the first rollout after every ``measure_freq`` timesteps (> 0, SB3's
        ``num_timesteps``); ``None``: :data:`DEFAULT_MEASURE_STEPS_PER_AGENT` steps of every agent, × N timesteps,
        resolved when training starts. The schedule follows ``model.num_timesteps``, so chunked or resumed ``learn``
        calls keep it
    :param window: env steps of every slot kept for the measurement (> 0)
    :param n_samples: size of the pooled observation set ``O'``, a random subset of the window's ``window × S``
        observations (all of them when fewer); ``None`` uses all
    :param config: CVAE and distance settings (:class:`~sb3_mapd.mapd.MAPDConfig`, or a mapping of its fields with
        ``cvae`` a mapping of :class:`~sb3_mapd.mapd.CVAEConfig` fields); the paper's by default
    :param customized: ``None`` for normal MAPD, an ``infos`` key (e.g. ``"landmark_distances"``) or a function
        ``fn(info_of_slot, agent) -> array`` for customized MAPD with ``c^{t+1}`` as the decoder target
    :param feature_index: entries of the ``infos`` array to keep (e.g. ``0`` for the distance to landmark 0)
    :param own_type: keep the entry at each slot's color instead (e.g. the distance to the agent's own landmark)
    :param features_fn: policy features of every agent on observations, ``fn(obs [M, D]) -> [N, M, P]``; defaults
        to ``model.policy.agent_features``. On an env with action masks a function with an ``action_masks`` parameter
        is called as ``fn(obs, action_masks=masks [M, A])``; any other gets the observations only
    :param types: type of each agent ``[N]`` for the same/cross-type means; read from the env's
        ``agent_types`` when ``None``
    :param log_pairs: also log one scalar per unordered pair ``mapd/d_i_j`` (``N (N − 1) / 2`` scalars)
    :param log_figure: log a heatmap figure when a TensorBoard output is configured
    :param prefix: logger key prefix
    :param seed: seed of the observation subsets
    :param verbose: 1 prints one line per measurement
    """

    def __init__(
        self,
        measure_freq: int | None = None,
        window: int = DEFAULT_WINDOW,
        n_samples: int | None = DEFAULT_N_SAMPLES,
        config: MAPDConfig | None = None,
        customized: str | FeatureFn | None = None,
        feature_index: int | Sequence[int] | None = None,
        own_type: bool = False,
        features_fn: FeaturesFn | None = None,
        types: Sequence[int] | np.ndarray | None = None,
        log_pairs: bool = False,
        log_figure: bool = True,
        prefix: str = "mapd",
        seed: int = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.measure_freq = None if measure_freq is None else checked_int("measure_freq", measure_freq)
        self._measure_freq = self.measure_freq  # in timesteps, resolved for the model's N in _init_callback
        self.window = checked_int("window", window)
        self.n_samples = None if n_samples is None else checked_int("n_samples", n_samples)
        if isinstance(config, dict):  # e.g. from a zoo YAML: {cvae: {epochs: 20}, distance: hellinger}
            try:
                config = MAPDConfig(**{**config, "cvae": CVAEConfig(**config.get("cvae", {}))})
            except TypeError as error:
                raise ValueError(f"config={config!r}: {error}") from None
        if config is not None and not isinstance(config, MAPDConfig):
            raise ValueError(f"config={config!r}: expected a MAPDConfig, a mapping of its fields, or None")
        self.config = config or MAPDConfig()
        if customized is None and (feature_index is not None or own_type):
            raise ValueError(f"feature_index={feature_index!r} / own_type={own_type!r} need customized= (an infos key)")
        self.feature = None if customized is None else InfoFeature(customized, feature_index, own_type)
        if features_fn is not None and not callable(features_fn):
            raise ValueError(f"features_fn={features_fn!r}: expected a function obs [M, D] -> features [N, M, P]")
        self.features_fn = features_fn
        self._features_fn_takes_masks = features_fn is not None and _takes_action_masks(features_fn)
        self.types = None if types is None else _int_array("types", types)
        if not isinstance(prefix, str) or not prefix:
            raise ValueError(f"prefix={prefix!r}: expected a non-empty string")
        self.prefix = prefix
        self.log_pairs = bool(log_pairs)
        self.log_figure = bool(log_figure)
        self.seed = int(seed)
        self.history: list[MAPDRecord] = []
        self.last_result: MAPDResult | None = None
        self._rng = np.random.default_rng(self.seed)
        self._last_measure_timestep = 0
        self._last_step_timestep = -1  # num_timesteps of the window's last row: a step forwarded twice is kept once
        self._pos = 0
        self._count = 0

    # -- what other callbacks read
    @property
    def latest(self) -> np.ndarray | None:
        """:return: the latest distance matrix ``[N, N]`` (a copy), or ``None`` before the first measurement"""
        return None if not self.history else self.history[-1].matrix.copy()

    @property
    def latest_timestep(self) -> int | None:
        """:return: ``num_timesteps`` at the latest measurement, or ``None`` before the first one"""
        return None if not self.history else self.history[-1].timestep

    @property
    def n_stored(self) -> int:
        """:return: env steps currently held in the window"""
        return self._count

    # -- SB3 hooks
    def _init_callback(self) -> None:
        if not isinstance(self.model, MultiAgentPPO):
            raise TypeError(
                f"MAPDCallback needs a sb3_mapd.MultiAgentPPO model, got {type(self.model).__name__}: it evaluates every "
                "agent's policy on the pooled observations"
            )
        self.n_agents = int(self.model.n_agents)
        self._measure_freq = per_agent_timesteps(
            "measure_freq", self.measure_freq, DEFAULT_MEASURE_STEPS_PER_AGENT, self.n_agents
        )
        self.slot_agents = np.asarray(self.model.slot_agent_ids, dtype=np.int64)  # [S]
        n_slots = self.slot_agents.shape[0]
        self.obs_dim = int(np.prod(self.model.observation_space.shape))
        if self.types is None:
            self.types = _env_types(self.training_env, self.n_agents)
        elif self.types.shape != (self.n_agents,):
            raise ValueError(f"types={self.types.tolist()}: expected one type per agent ({self.n_agents})")
        self.slot_types = None if self.types is None else self.types[self.slot_agents]  # [S]
        shape = (self.window, n_slots, self.obs_dim)
        if getattr(self, "_window_model", None) is self.model and self._obs.shape == shape:
            return  # a further learn() call on the same model: the window goes on
        pending = getattr(self, "_pending_window", None)
        if pending is not None and pending["window_obs"].shape == shape:  # restored by load
            self._window_model = self.model
            self._obs, self._valid = pending["window_obs"].copy(), pending["window_valid"].copy()
            self._custom = pending["window_custom"].copy() if "window_custom" in pending else None
            self._masks = pending["window_masks"].copy() if "window_masks" in pending else None
            self._pos, self._count = int(pending["pos"]), int(pending["count"])
            self._pending_window = None
            return
        self._window_model = self.model
        self._obs = np.zeros(shape, dtype=np.float32)  # [W, S, D]
        self._custom: np.ndarray | None = None  # [W, S, C], allocated at the first step
        self._masks: np.ndarray | None = None  # [W, S, A], allocated at the first step with action masks
        self._valid = np.zeros((self.window, n_slots), dtype=bool)  # [W, S]
        self._pos = self._count = 0

    def _on_training_start(self) -> None:
        # the schedule follows num_timesteps: a chunked learn(reset_num_timesteps=False) keeps it, a reset restarts it
        self._last_measure_timestep = min(self._last_measure_timestep, int(self.model.num_timesteps))

    def _on_step(self) -> bool:
        if int(self.num_timesteps) == self._last_step_timestep:
            return True  # this step is already in the window (forwarded by another callback too)
        self._last_step_timestep = int(self.num_timesteps)
        obs = np.asarray(self.model._last_obs, dtype=np.float32).reshape(self.slot_agents.shape[0], self.obs_dim)  # [S, D]
        row = self._pos
        self._obs[row] = obs
        if self.feature is not None:
            custom = self.feature.read(self.locals["infos"], self.slot_agents, self.slot_types)  # [S, C]
            if self._custom is None:
                self._custom = np.zeros((self.window, *custom.shape), dtype=np.float32)  # [W, S, C]
            elif custom.shape != self._custom.shape[1:]:
                raise ValueError(f"customized feature changed shape from {self._custom.shape[1:]} to {custom.shape}")
            self._custom[row] = custom
            self._valid[row] = ~np.asarray(self.locals["dones"], dtype=bool)  # c^{t+1} of a reset copy is not o^t's
        self._record_masks(row, self.locals.get("action_masks"))
        self._pos = (row + 1) % self.window
        self._count = min(self._count + 1, self.window)
        return True

    def _record_masks(self, row: int, masks: np.ndarray | None) -> None:
        """Keep the action masks ``[S, A]`` the rollout loop sampled ``_last_obs`` under (``None`` without masks).

        Rows recorded without masks (before the masks appeared, or after they went) count as all actions available.
        """
        if masks is None and self._masks is None:
            return
        if masks is None:
            self._masks[row] = True
            return
        masks = np.asarray(masks, dtype=bool).reshape(self.slot_agents.shape[0], -1)  # [S, A]
        if self._masks is None or self._masks.shape[1:] != masks.shape:
            self._masks = np.ones((self.window, *masks.shape), dtype=bool)  # [W, S, A]
        self._masks[row] = masks

    def _on_rollout_end(self) -> None:
        if self.num_timesteps - self._last_measure_timestep >= self._measure_freq and self._count > 0:
            self.measure()

    # -- measurement
    def _agent_features(self, obs: np.ndarray, masks: np.ndarray | None = None) -> th.Tensor:
        """Every agent's policy features on ``obs [M, D]`` (under the action masks ``[M, A]``) → ``[N, M, P]``."""
        if self.features_fn is None:
            return self.model.policy.agent_features(obs, action_masks=masks)
        if masks is not None and self._features_fn_takes_masks:
            raw = self.features_fn(obs, action_masks=masks)
        else:
            raw = self.features_fn(obs)
        features = as_tensor(raw, "features_fn output")  # [N, M, P]
        if features.dim() != 3 or features.shape[:2] != (self.n_agents, obs.shape[0]):
            raise ValueError(f"features_fn must return [{self.n_agents}, {obs.shape[0]}, P], got {tuple(features.shape)}")
        return features

    def _own_features(self, obs: np.ndarray, agents: np.ndarray, masks: np.ndarray | None = None) -> th.Tensor:
        """Each row's own agent's policy features ``[K, P]`` for ``obs [K, D]``, ``agents [K]`` (masks ``[K, A]``)."""
        if self.features_fn is not None:
            return self._agent_features(obs, masks)[th.as_tensor(agents), th.arange(obs.shape[0])]  # [K, P]
        return own_agent_features(self.model.policy, obs, agents, masks)

    def stored_window(self, customized: bool | None = None) -> Window:
        """The steps stored so far, as the :class:`~sb3_mapd.mapd.window.Window` a measurement reads (views, no copies).

        :param customized: whether to include the customized features and their validity (``None``: in customized mode)
        :return: the window of the last ``min(window, steps seen)`` steps of every slot
        """
        count = self._count
        customized = self.feature is not None if customized is None else customized
        return Window(
            self._obs[:count],  # [W', S, D]
            self.slot_agents,
            self._custom[:count] if customized else None,  # [W', S, C]
            self._valid[:count] if customized else None,  # [W', S]
            masks=None if self._masks is None else self._masks[:count],  # [W', S, A]
        )

    def measure(self) -> MAPDResult:
        """Measure now on the current window, record the result in :attr:`history` and log it.

        :return: the full result of the measurement
        :raises ValueError: when the window is empty (or holds no valid customized pair)
        """
        if self._count == 0:
            raise ValueError("the window is empty: MAPDCallback.measure needs at least one recorded step")
        start = time.perf_counter()
        window = self.stored_window()
        result, _ = measure_window(window, self._agent_features, self._own_features, self.config, self.n_samples, self._rng)
        seconds = time.perf_counter() - start
        same, cross = type_means(result.matrix, self.types)
        record = MAPDRecord(int(self.num_timesteps), result.matrix, result.mean_distance, same, cross, seconds)
        self.history.append(record)
        self.last_result = result
        self._last_measure_timestep = int(self.num_timesteps)
        self._log(record)
        return result

    def _log(self, record: MAPDRecord) -> None:
        p = self.prefix
        self.logger.record(f"{p}/mean_distance", record.mean_distance)
        if self.types is not None:
            self.logger.record(f"{p}/same_type_mean", record.same_type_mean)
            self.logger.record(f"{p}/cross_type_mean", record.cross_type_mean)
        self.logger.record(f"{p}/seconds", record.seconds)
        if self.log_pairs:
            for i, j in zip(*np.triu_indices(self.n_agents, k=1)):
                self.logger.record(f"{p}/d_{i}_{j}", float(record.matrix[i, j]))
        if self.log_figure and any(isinstance(f, TensorBoardOutputFormat) for f in self.logger.output_formats):
            title = f"{p} at {record.timestep} steps" + (f" ({self.feature.name})" if self.feature else "")
            figure = plot_distance_heatmap(record.matrix, types=self.types, title=title)
            self.logger.record(f"{p}/heatmap", Figure(figure, close=True), exclude=FIGURE_EXCLUDE)
        if self.verbose >= 1:
            types = ""
            if self.types is not None:
                types = f", same {record.same_type_mean:.3f}, cross {record.cross_type_mean:.3f}"
            print(f"{p} at {record.timestep}: mean {record.mean_distance:.3f}{types} ({record.seconds:.2f} s)")

    # -- persistence
    def settings(self) -> dict[str, Any]:
        """:return: the constructor's arguments, JSON-ready; a function (``customized``, ``features_fn``) is recorded
        as ``"<function>"`` and must be given again to :meth:`load`."""
        source = None if self.feature is None else self.feature.source
        index = None if self.feature is None or self.feature.feature_index is None else self.feature.feature_index.tolist()
        return {
            "measure_freq": self.measure_freq,
            "window": self.window,
            "n_samples": self.n_samples,
            "config": asdict(self.config),
            "customized": FUNCTION if callable(source) else source,
            "feature_index": index,
            "own_type": bool(self.feature is not None and self.feature.own_type),
            "features_fn": None if self.features_fn is None else FUNCTION,
            "types": None if self.types is None else self.types.tolist(),
            "log_pairs": self.log_pairs,
            "log_figure": self.log_figure,
            "prefix": self.prefix,
            "seed": self.seed,
            "verbose": self.verbose,
        }

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The schedule, the window, the subset generator and the history, as plain arrays (no pickles).

        :return: arrays for :func:`numpy.savez`: the history under ``timesteps [R]``, ``matrices [R, N, N]``,
            ``mean_distance``, ``same_type_mean``, ``cross_type_mean``, ``seconds`` ``[R]``; the window under
            ``window_*``.
        """
        state: dict[str, np.ndarray] = {
            "last_measure_timestep": np.asarray(self._last_measure_timestep, dtype=np.int64),
            "last_step_timestep": np.asarray(self._last_step_timestep, dtype=np.int64),
            "pos": np.asarray(self._pos, dtype=np.int64),
            "count": np.asarray(self._count, dtype=np.int64),
            "rng_state": np.asarray(json.dumps(self._rng.bit_generator.state)),
            **self._history_arrays(),
        }
        if getattr(self, "n_agents", None) is not None:
            state["n_agents"] = np.asarray(self.n_agents, dtype=np.int64)
        if getattr(self, "_window_model", None) is not None:
            state["window_obs"], state["window_valid"] = self._obs, self._valid
            if self._custom is not None:
                state["window_custom"] = self._custom
            if self._masks is not None:
                state["window_masks"] = self._masks
        return state

    def restore_state(
        self, state: dict[str, np.ndarray], source: str = "MAPDCallback state", n_agents: int | None = None
    ) -> None:
        """Restore :meth:`state_arrays`' arrays; the window is used at the next ``learn`` if its shape fits the model.

        Every entry is checked first (types, shapes, ranges, the window against ``window``, the history's agents
        against ``n_agents``); nothing is changed when one is wrong.

        :param state: the arrays
        :param source: where they come from (a file), named in the errors
        :param n_agents: the agents the history must have; ``None``: any (the same for every measurement)
        :raises StateFileError: (a ``ValueError``) naming ``source`` and the first bad entry
        """
        missing = [key for key in ("last_measure_timestep", "pos", "count", "rng_state", "timesteps") if key not in state]
        if missing:
            raise StateFileError(f"{source}: MAPDCallback state lacks {missing}")
        last_measure = int_entry(state, "last_measure_timestep", source, 0)
        last_step = int_entry(state, "last_step_timestep", source, -1, default=-1)
        pos, count = int_entry(state, "pos", source, 0), int_entry(state, "count", source, 0)
        if pos >= self.window or count > self.window:
            raise StateFileError(
                f"{source}: pos={pos}, count={count}: expected pos < window={self.window} and count <= window"
            )
        rng_state = json_entry(state, "rng_state", source, "MAPDCallback state", dict)
        history = self._checked_history(state, source, n_agents)
        window = {}
        if "window_obs" in state:
            obs = array_entry(state, "window_obs", source, "f", (self.window, None, None))  # [W, S, D]
            slots = obs.shape[1]
            window["window_obs"] = obs.astype(np.float32)
            window["window_valid"] = array_entry(state, "window_valid", source, "b", (self.window, slots))  # [W, S]
            if "window_custom" in state:
                window["window_custom"] = array_entry(state, "window_custom", source, "f", (self.window, slots, None))
            if "window_masks" in state:
                window["window_masks"] = array_entry(state, "window_masks", source, "b", (self.window, slots, None))
            if not np.isfinite(obs).all():
                raise StateFileError(f"{source}: the window's observations must be finite")
        generator = np.random.default_rng(self.seed)
        try:
            generator.bit_generator.state = rng_state
        except (TypeError, ValueError, KeyError) as error:
            raise StateFileError(f"{source}: rng_state is not a state of numpy's generator: {error}") from None
        self._last_measure_timestep, self._last_step_timestep = last_measure, last_step
        self._rng = generator
        self.history = history
        self._window_model = None
        self._pending_window = None
        if window:
            self._pending_window = {**window, "pos": np.asarray(pos), "count": np.asarray(count)}

    def _checked_history(self, state: dict[str, np.ndarray], source: str, n_agents: int | None) -> list[MAPDRecord]:
        timesteps = array_entry(state, "timesteps", source, "iu", (None,))
        rounds = timesteps.shape[0]
        n = n_agents if n_agents is not None else (int(state["matrices"].shape[-1]) if "matrices" in state else 0)
        matrices = array_entry(state, "matrices", source, "f", (rounds, n, n))
        if (timesteps < 0).any() or (np.diff(timesteps) < 0).any():
            raise StateFileError(f"{source}: the measurements' timesteps must be >= 0 and in order")
        if not np.isfinite(matrices).all() or (matrices < 0).any():
            raise StateFileError(f"{source}: the measured distance matrices must hold finite distances >= 0")
        for key in ("mean_distance", "same_type_mean", "cross_type_mean", "seconds"):
            array_entry(state, key, source, "f", (rounds,))
        return self._records_from(state)

    def _history_arrays(self) -> dict[str, np.ndarray]:
        n = self.history[0].matrix.shape[0] if self.history else getattr(self, "n_agents", 0)
        return {
            "timesteps": np.asarray([r.timestep for r in self.history], dtype=np.int64),
            "matrices": np.asarray([r.matrix for r in self.history], dtype=np.float64).reshape(len(self.history), n, n),
            "mean_distance": np.asarray([r.mean_distance for r in self.history], dtype=np.float64),
            "same_type_mean": np.asarray([r.same_type_mean for r in self.history], dtype=np.float64),
            "cross_type_mean": np.asarray([r.cross_type_mean for r in self.history], dtype=np.float64),
            "seconds": np.asarray([r.seconds for r in self.history], dtype=np.float64),
        }

    @staticmethod
    def _records_from(arrays: dict[str, np.ndarray]) -> list[MAPDRecord]:
        return [
            MAPDRecord(int(t), np.asarray(m), float(mean), float(same), float(cross), float(sec))
            for t, m, mean, same, cross, sec in zip(
                arrays["timesteps"],
                arrays["matrices"],
                arrays["mean_distance"],
                arrays["same_type_mean"],
                arrays["cross_type_mean"],
                arrays["seconds"],
            )
        ]

    def save(self, path: str | Path) -> Path:
        """Write the callback to ``<path>.npz`` (no pickles), and its history as ``<path>.csv`` beside it.

        The archive holds the settings (``settings``, JSON), the schedule, the window and the history
        (:meth:`state_arrays`); the CSV one row per measurement and ordered pair: ``timestep, agent_i, agent_j,
        distance``. A ``.npz`` / ``.csv`` suffix of ``path`` is replaced.

        :param path: output path
        :return: the ``.npz`` written
        """
        base = Path(path)
        if base.suffix in (".npz", ".csv"):
            base = base.with_suffix("")
        base.parent.mkdir(parents=True, exist_ok=True)
        npz_path, csv_path = base.with_name(base.name + ".npz"), base.with_name(base.name + ".csv")
        atomic_savez(npz_path, settings=np.asarray(json.dumps(self.settings())), **self.state_arrays())
        text = io.StringIO(newline="")
        writer = csv.writer(text)
        writer.writerow(["timestep", "agent_i", "agent_j", "distance"])
        for record in self.history:
            for (i, j), value in np.ndenumerate(record.matrix):
                writer.writerow([record.timestep, i, j, f"{value:.10g}"])
        atomic_write_text(csv_path, text.getvalue())
        return npz_path

    @classmethod
    def load(cls, path: str | Path, n_agents: int | None = None, **overrides: Any) -> MAPDCallback:
        """The callback written by :meth:`save`: same settings, schedule, window and history (``.history``).

        :param path: the ``.npz`` file (or its path without suffix)
        :param n_agents: the agents of the model the callback will measure; ``None`` skips that check
        :param overrides: constructor arguments to use instead of the saved ones; a function the saved callback had
            (``customized``, ``features_fn``) must be given here
        :return: the callback, to pass to ``learn(..., reset_num_timesteps=False)`` of the loaded model
        :raises StateFileError: (a ``ValueError``) if the file is missing, damaged or not a MAPDCallback file, holds
            another number of agents than ``n_agents``, or a saved function is not given again
        """
        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        state = read_npz(path, "MAPDCallback state")
        if "settings" not in state or "last_measure_timestep" not in state:
            raise StateFileError(f"{str(path)!r} is not a MAPDCallback file (written by MAPDCallback.save)")
        settings = {**json_entry(state, "settings", path, "MAPDCallback state", dict), **overrides}
        state.pop("settings")
        saved_n = int_entry(state, "n_agents", path, 1, default=0) or None
        if n_agents is not None and saved_n is not None and saved_n != n_agents:
            raise StateFileError(f"{str(path)!r} holds the MAPD state of {saved_n} agents, but the model has {n_agents}")
        for name in ("customized", "features_fn"):
            if settings.get(name) == FUNCTION:
                raise StateFileError(f"the saved MAPDCallback used a function as {name}: pass it again, load(path, {name}=fn)")
        try:
            callback = cls(**settings)
        except (TypeError, ValueError) as error:
            raise StateFileError(f"{str(path)!r}: its settings are refused: {' '.join(str(error).split())[:300]}") from None
        callback.restore_state(state, source=repr(str(path)), n_agents=saved_n or n_agents)
        return callback


#: How :meth:`MAPDCallback.settings` records a function argument, which is not saved.
FUNCTION = "<function>"


def _takes_action_masks(fn: Callable[..., Any]) -> bool:
    """Whether ``fn`` has an ``action_masks`` parameter (or takes ``**kwargs``)."""
    try:
        parameters = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):  # no signature to read (some builtins)
        return False
    return any(p.name == "action_masks" or p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters)


def _int_array(name: str, value: Sequence[int] | np.ndarray) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 1 or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{name}={value!r}: expected a 1-D sequence of integers")
    return array.astype(np.int64)


def _env_types(env: Any, n_agents: int) -> np.ndarray | None:
    """The env's ``agent_types`` (type of each agent ``[N]``), or ``None`` when it has none."""
    if env is None:
        return None
    try:
        types = np.asarray(env.get_attr("agent_types", indices=[0])[0])
    except (AttributeError, NotImplementedError, IndexError, TypeError):
        return None
    if types.shape != (n_agents,) or not np.issubdtype(types.dtype, np.integer):
        return None
    return types.astype(np.int64)
