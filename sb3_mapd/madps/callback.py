"""``MADPSCallback``: multi-agent dynamic parameter sharing during SB3 training (§5.1 of the paper).

Every ``every`` env steps (agent-steps per agent; :mod:`sb3_mapd.schedule`) a *round* takes the latest MAPD matrix
and applies the fusion / division rule of
:func:`sb3_mapd.madps.apply_sharing_rule` to the shallow and deep groups of ``model.policy.sharing``: a
shared shallow copy is divided when two of its agents are farther apart than ``epsilon2`` (the leaver's new
copy starts from the parameters and optimizer moments of the one it leaves), agents on different shallow
copies are fused below ``epsilon1``, deep copies below ``epsilon0``; at most one change per agent per round and
layer group (``rule="layerwise"``; ``rule="clusters"``, the default, also divides a shallow copy holding separate
clusters of agents) or over both groups (``rule="paper"``). The critic follows the deep group (the policy's
``critic_follows``).

**Schedule.** Rounds follow ``model.num_timesteps``: ``learn`` in chunks (``reset_num_timesteps=False``) gives the
same rounds at the same timesteps as one call, and the MAPD window carries over between the calls. With
``backoff > 1`` the interval grows by that factor after every round that changes nothing (up to ``max_every``) and
returns to ``every`` after a round that changes something: once the sharing has settled, measurements, the cost of
a round, become rare, and a change of the distances is still answered.

**Timing.** A round runs at the start of a rollout, so the policy never changes in the middle of the data PPO
trains on: the rollout after a round is collected and trained with the new structure. The distance matrix is
measured right then on the MAPD window (the last ``window`` env steps of every slot), with the current policy.

**Initial scheme.** MADPS restructures whatever sharing the model starts with: ``sharing="madps"`` (shallow
shared, deep independent, the paper's choice), ``"fps"`` (fully shared), ``"nps"`` (independent), or SePS's
clusters set by a :class:`sb3_mapd.seps.SePSCallback` listed before it (in every group, or with ``groups=["shallow"]``
on ``"madps"`` in the shallow group only: the zoo starts ``seps`` and ``seps_shallow``).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd.common.validation import checked_int
from sb3_mapd.madps.plots import plot_sharing_timeline
from sb3_mapd.madps.rule import RuleName, SharingOperation, SharingThresholds, apply_sharing_rule, checked_rule
from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.mapd.cvae import CVAEConfig
from sb3_mapd.mapd.measure import MAPDConfig
from sb3_mapd.ppo import MultiAgentPPO
from sb3_mapd.schedule import ScheduleUnit, checked_unit, clock

#: Default round interval in env steps (agent-steps per agent): 200k agent-steps at N = 15, 400k at N = 30.
DEFAULT_EVERY = 15_000


@dataclass
class MADPSRecord:
    """One round of MADPS.

    :param timestep: ``num_timesteps`` at the round.
    :param matrix: the distances the rule saw ``[N, N]``.
    :param shallow: shallow assignment after the round ``[N]``.
    :param deep: deep assignment after the round ``[N]``.
    :param operations: what the round changed, in order.
    """

    timestep: int
    matrix: np.ndarray
    shallow: np.ndarray
    deep: np.ndarray
    operations: tuple[SharingOperation, ...]

    @property
    def mean_distance(self) -> float:
        n = self.matrix.shape[0]
        return float(self.matrix.sum() / max(n * (n - 1), 1))


class MADPSCallback(BaseCallback):
    """Fuse and divide layer-group copies of a :class:`sb3_mapd.MultiAgentPPO` as policy distances cross thresholds.

    :param epsilon1: the shallow fusion threshold ε1 (the paper's single hyperparameter).
    :param epsilon2: shallow division threshold; default ``2 * epsilon1``. Must be ``>= 2 * epsilon1``: see
        :class:`sb3_mapd.madps.SharingThresholds` for why the triangle inequality demands it.
    :param epsilon0: deep fusion threshold; default ``epsilon1`` with ``rule="layerwise"`` or ``"clusters"``,
        ``epsilon1 / 2`` (the paper's) with ``rule="paper"``.
    :param every: env steps between rounds (> 0).
    :param warmup: no round before this many env steps (>= 0): with ``init="identical"`` every independent copy
        starts identical (distance 0), so a round before the policies have diverged fuses them all.
    :param backoff: factor (>= 1) by which the interval grows after a round without change; 1 keeps it fixed.
    :param max_every: largest interval reached by backing off (>= ``every``); ``None`` means ``8 * every``.
    :param unit: the unit of ``every``, ``warmup`` and ``max_every``: ``"env_steps"`` (agent-steps per agent, the same
        experience per agent whatever ``N``) or ``"agent_steps"`` (SB3 timesteps); see :mod:`sb3_mapd.schedule`.
    :param rule: ``"layerwise"`` (one change per agent per round in each layer group, deep guard ``epsilon2``, an
        agent with no copy mate closer than the fusion threshold may be re-homed), ``"clusters"`` (the layerwise rule,
        and a shallow copy whose members form two or more clusters at ``epsilon1`` is divided into one copy per cluster)
        or ``"paper"`` (one change per agent per round over both groups); see :mod:`sb3_mapd.madps.rule`.
    :param mapd: a :class:`sb3_mapd.MAPDCallback` (also passed to ``learn``) whose window and latest matrix the
        rounds use; ``None`` builds an internal one from ``mapd_kwargs``.
    :param mapd_kwargs: arguments of the internal MAPD callback (``window``, ``n_samples``, ``config``, ...).
    :param verbose: 1 prints one line per round.
    """

    def __init__(
        self,
        epsilon1: float = 0.5,
        epsilon2: float | None = None,
        epsilon0: float | None = None,
        every: int = DEFAULT_EVERY,
        warmup: int = 0,
        backoff: float = 1.0,
        max_every: int | None = None,
        unit: ScheduleUnit = "env_steps",
        rule: RuleName = "clusters",
        mapd: MAPDCallback | None = None,
        mapd_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        epsilon: float | None = None,
    ):
        super().__init__(verbose)
        if epsilon is not None:
            warnings.warn("MADPSCallback(epsilon=...) is now epsilon1=...", DeprecationWarning, stacklevel=2)
            epsilon1 = epsilon
        self.rule = checked_rule(rule)
        if epsilon0 is None and rule != "paper":
            epsilon0 = epsilon1
        self.thresholds = SharingThresholds(epsilon1, epsilon2, epsilon0)
        self.every = checked_int("every", every)
        self.warmup = checked_int("warmup", warmup, minimum=0)
        if isinstance(backoff, bool) or not isinstance(backoff, int | float) or not backoff >= 1 or backoff == float("inf"):
            raise ValueError(f"backoff={backoff!r}: expected a finite number >= 1 (1 keeps the interval fixed)")
        self.backoff = float(backoff)
        self.max_every = 8 * self.every if max_every is None else checked_int("max_every", max_every, minimum=self.every)
        self.unit = checked_unit(unit)
        self.interval = self.every  # the current interval, grown by backoff while rounds change nothing
        if mapd is not None and not isinstance(mapd, MAPDCallback):
            raise ValueError(f"mapd={mapd!r}: expected a MAPDCallback or None")
        if mapd is not None and mapd_kwargs:
            raise ValueError("pass either mapd= or mapd_kwargs=, not both")
        self._owns_mapd = mapd is None
        # the internal measurement runs only when a round asks for it
        self.mapd = mapd if mapd is not None else MAPDCallback(**{**(mapd_kwargs or {}), "every": 2**62, "log_figure": False})
        self.history: list[MADPSRecord] = []
        self._last_round = 0

    # -- SB3 hooks
    def _init_callback(self) -> None:
        if not isinstance(self.model, MultiAgentPPO):
            raise TypeError(
                f"MADPSCallback needs a sb3_mapd.MultiAgentPPO model, got {type(self.model).__name__}: it restructures "
                "the per-agent layer groups of MultiAgentPolicy"
            )
        if self._owns_mapd:
            self.mapd.init_callback(self.model)

    def _on_training_start(self) -> None:
        if not self._owns_mapd and getattr(self.mapd, "model", None) is not self.model:
            raise ValueError("the MAPDCallback given to MADPSCallback must also be passed to learn(), before it")
        if self._owns_mapd:
            self.mapd.on_training_start(self.locals, self.globals)
        # the schedule follows num_timesteps: a chunked learn(reset_num_timesteps=False) keeps it, a reset restarts it
        if int(self.model.num_timesteps) < self._last_round:
            self._last_round, self.interval = 0, self.every
        self._log_structure()

    def _on_step(self) -> bool:
        if self._owns_mapd:
            self.mapd.update_locals(self.locals)
            self.mapd.on_step()
        return True

    def _on_rollout_start(self) -> None:
        n_agents = self.model.n_agents
        now = clock(self.num_timesteps, n_agents, self.unit)
        due = now - clock(self._last_round, n_agents, self.unit) >= self.interval and now >= self.warmup
        if due and self.mapd.n_stored > 0:
            self.run_round()

    # -- a round
    def run_round(self) -> MADPSRecord:
        """Measure (or reuse a fresh measurement), apply the rule to the policy, record and log the round."""
        fresh = self.mapd.latest_timestep is not None and self.mapd.latest_timestep > self._last_round
        matrix = self.mapd.latest if fresh else self.mapd.measure().matrix  # [N, N]
        sharing = self.model.policy.sharing
        decision = apply_sharing_rule(matrix, sharing.shallow, sharing.deep, self.thresholds, rule=self.rule)
        with sharing.changing():  # the stored copies move once for the whole round
            for operation in decision.operations:
                if operation.kind == "divide":
                    new_copy = sharing.divide(operation.group, operation.agent)
                    if new_copy != operation.copy:
                        raise RuntimeError(f"division gave copy {new_copy}, the rule planned {operation.copy}")
                else:
                    sharing.fuse(operation.group, operation.agent, operation.copy)
        if not (np.array_equal(sharing.shallow, decision.shallow) and np.array_equal(sharing.deep, decision.deep)):
            raise RuntimeError("the policy's sharing does not match the rule's decision after applying it")
        record = MADPSRecord(int(self.num_timesteps), matrix, sharing.shallow, sharing.deep, decision.operations)
        self.history.append(record)
        self._last_round = int(self.num_timesteps)
        self.interval = self.every if decision.changed else min(int(self.interval * self.backoff), self.max_every)
        self._log_structure(record)
        return record

    def _log_structure(self, record: MADPSRecord | None = None) -> None:
        sharing = self.model.policy.sharing
        self.logger.record("madps/shallow_copies", sharing.n_copies("shallow"))
        self.logger.record("madps/deep_copies", sharing.n_copies("deep"))
        self.logger.record("madps/shallow_assignment", " ".join(map(str, sharing.shallow)), exclude=("tensorboard",))
        self.logger.record("madps/deep_assignment", " ".join(map(str, sharing.deep)), exclude=("tensorboard",))
        if record is not None:
            self.logger.record("madps/changes", len(record.operations))
            self.logger.record("madps/mean_distance", record.mean_distance)
            if self.verbose >= 1:
                print(
                    f"MADPS round at {record.timestep}: mean distance {record.mean_distance:.3f}, "
                    f"{len(record.operations)} changes, shallow {sharing.shallow.tolist()}, deep {sharing.deep.tolist()}"
                )

    # -- persistence
    def save_state(self, path: str | Path) -> Path:
        """Write everything needed to continue training with the same schedule to ``<path>.npz`` (no pickles): the
        settings, the rounds so far, the current interval and, for the internal MAPD window, the window itself.

        :param path: output path (``.npz`` added if missing)
        :return: the file written
        """
        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        mapd_settings = None
        if self._owns_mapd:
            mapd_settings = {
                "window": self.mapd.window,
                "n_samples": self.mapd.n_samples,
                "seed": self.mapd.seed,
                "config": {**asdict(self.mapd.config), "cvae": self.mapd.config.cvae.to_dict()},
            }
        operations = [[list(op) for op in r.operations] for r in self.history]  # the rule's operations hold plain ints
        settings = {
            **{name: getattr(self.thresholds, name) for name in ("epsilon1", "epsilon2", "epsilon0")},
            **{name: getattr(self, name) for name in ("every", "warmup", "backoff", "max_every", "unit", "rule", "verbose")},
        }
        arrays = {
            "settings": np.asarray(json.dumps({"madps": settings, "mapd": mapd_settings})),
            "last_round": np.asarray(self._last_round, dtype=np.int64),
            "interval": np.asarray(self.interval, dtype=np.int64),
            "operations": np.asarray(json.dumps(operations)),
            **{f"rounds_{key}": value for key, value in self._history_arrays().items()},
        }
        if self._owns_mapd:
            arrays.update({f"mapd_{key}": value for key, value in self.mapd.state_dict().items()})
        np.savez(path, **arrays)
        return path

    @classmethod
    def load_state(cls, path: str | Path, mapd: MAPDCallback | None = None) -> MADPSCallback:
        """A callback that goes on from :meth:`save_state`'s file: same settings, rounds, interval and window.

        :param path: the ``.npz`` file (or its path without suffix)
        :param mapd: the external MAPD callback to use, if the saved callback had one (its window is not saved)
        :return: the callback, to pass to ``learn(..., reset_num_timesteps=False)`` of the loaded model
        :raises ValueError: if the file is not a MADPS state file
        """
        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        with np.load(path, allow_pickle=False) as data:
            state = {key: data[key] for key in data.files}
        if "settings" not in state or "last_round" not in state:
            raise ValueError(f"{str(path)!r} is not a MADPSCallback state file (written by MADPSCallback.save_state)")
        settings = json.loads(str(state["settings"]))
        mapd_settings = settings["mapd"]
        if mapd_settings is not None and mapd is None:
            config = dict(mapd_settings.pop("config"))
            config["cvae"] = CVAEConfig(**config["cvae"])
            callback = cls(**settings["madps"], mapd_kwargs={**mapd_settings, "config": MAPDConfig(**config)})
            callback.mapd.load_state_dict({k[len("mapd_") :]: v for k, v in state.items() if k.startswith("mapd_")})
        else:
            callback = cls(**settings["madps"], mapd=mapd)
        callback._last_round = int(state["last_round"])
        callback.interval = int(state["interval"])
        rounds = {k[len("rounds_") :]: v for k, v in state.items() if k.startswith("rounds_")}
        operations = json.loads(str(state["operations"]))
        columns = (rounds["timesteps"], rounds["matrices"], rounds["shallow"], rounds["deep"], operations)
        callback.history = [
            MADPSRecord(int(t), np.asarray(m), np.asarray(sh), np.asarray(dp), tuple(SharingOperation(*op) for op in ops))
            for t, m, sh, dp, ops in zip(*columns)
        ]
        return callback

    def _history_arrays(self) -> dict[str, np.ndarray]:
        n = self.history[0].matrix.shape[0] if self.history else (self.model.n_agents if self.model is not None else 0)
        rounds = len(self.history)
        return {
            "timesteps": np.asarray([r.timestep for r in self.history], dtype=np.int64),
            "matrices": np.asarray([r.matrix for r in self.history], dtype=np.float64).reshape(rounds, n, n),
            "shallow": np.asarray([r.shallow for r in self.history], dtype=np.int64).reshape(rounds, n),
            "deep": np.asarray([r.deep for r in self.history], dtype=np.int64).reshape(rounds, n),
            "changes": np.asarray([len(r.operations) for r in self.history], dtype=np.int64),
        }

    def save(self, path: str | Path) -> Path:
        """Write the rounds to ``<path>.npz``: ``timesteps [R]``, ``matrices [R, N, N]``, ``shallow [R, N]``,
        ``deep [R, N]``, ``changes [R]``."""
        path = Path(path)
        path = path if path.suffix == ".npz" else path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **self._history_arrays())
        return path

    def plot(self, types: np.ndarray | None = None) -> Figure:
        """The sharing timeline of the rounds so far (:func:`sb3_mapd.madps.plots.plot_sharing_timeline`)."""
        if not self.history:
            raise ValueError("no MADPS round yet: nothing to plot")
        return plot_sharing_timeline(
            [r.timestep for r in self.history],
            np.stack([r.shallow for r in self.history]),
            np.stack([r.deep for r in self.history]),
            [r.mean_distance for r in self.history],
            types=self.mapd.types if types is None else types,
        )
