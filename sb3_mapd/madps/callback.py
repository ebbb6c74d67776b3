"""``MADPSCallback``: multi-agent dynamic parameter sharing during SB3 training (§5.1 of the paper).

``MADPSCallback()`` is the validated setting (that of ``zoo_configs/madps.yml``), start included;
``MADPSCallback.paper()`` the paper's (:mod:`sb3_mapd.madps.settings`). Every argument left at ``None`` takes its
setting's value.

**Start.** Before the first update the callback runs its start: by default (``start="seps_shallow"``) SePS's
pretraining (:class:`sb3_mapd.seps.SePSCallback`, random actions not counted in ``num_timesteps``) and one shallow
copy per SePS cluster; on a model built with ``sharing="madps"`` (shallow shared, deep and critic one copy per agent)
that is the paper's start within SePS's clusters. ``start="seps"`` sets every layer group to the clusters,
``start="model"`` keeps whatever the model starts with (``"madps"``, the paper's start, ``"nps"``, ``"fps"``, ...).

**Rounds.** Every ``round_freq`` timesteps (SB3's ``num_timesteps``; :mod:`sb3_mapd.common.schedule`) a *round* measures
MAPD on the window of the callback's :class:`sb3_mapd.MAPDCallback` and applies the fusion / division rule of
:func:`sb3_mapd.madps.apply_sharing_rule` to the shallow and deep groups of ``model.policy.sharing``: a shared shallow
copy is divided when two of its agents are farther apart than ``epsilon2`` (the leaver's new copy starts from the
parameters and optimizer moments of the one it leaves), agents on different shallow copies are fused below
``epsilon1``, deep copies below ``epsilon0``; at most one change per agent per round and layer group
(``rule="layerwise"``; ``rule="clusters"`` also divides a shallow copy holding separate clusters of agents) or over
both groups (``rule="paper"``). The critic follows the deep group (the policy's ``critic_follows``).

**Schedule.** Rounds follow ``model.num_timesteps``: ``learn`` in chunks (``reset_num_timesteps=False``) gives the
same rounds at the same timesteps as one call, and the MAPD window carries over between the calls. With
``backoff > 1`` the interval grows by that factor after every round that changes nothing (up to ``max_round_freq``)
and returns to ``round_freq`` after a round that changes something: once the sharing has settled, measurements, the
cost of a round, become rare, and a change of the distances is still answered.

**Waiting for movement.** A due round first checks that the policies have moved far enough from the untrained
policy for a distance below ε1 to mean something: until the agents' mean MAPD from it reaches ``min_movement``
(ε1 / 2 in the validated setting: two agents can be ε1 apart only once they have moved that far,
:mod:`sb3_mapd.madps.movement`), the round changes nothing and the interval backs off as after a round without
change. Once reached, the check is not made again. The checks are kept in :attr:`MADPSCallback.movement`.

**Settled.** Once every agent shares one shallow and one deep copy, MAPD between any two is 0 and no round can
divide them: no further round is run or measured (:attr:`MADPSCallback.settled`).

**Timing.** A round runs at the start of a rollout, so the policy never changes in the middle of the data PPO
trains on: the rollout after a round is collected and trained with the new structure. The distance matrix is
measured right then on the MAPD window (the last ``window`` steps of every slot), with the current policy.

**Measurement.** The callback owns its MAPD callback and forwards SB3's hooks to it; ``mapd=`` gives one of your own
(e.g. to log its heatmaps on a schedule of its own), which it drives the same way, whether or not it is also listed
in ``learn``'s callbacks, and in any place there.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd.common.files import StateFileError, array_entry, atomic_savez, int_entry, json_entry, read_npz
from sb3_mapd.common.schedule import per_agent_timesteps
from sb3_mapd.common.validation import checked_choice, checked_float, checked_int, one_line
from sb3_mapd.madps.movement import policy_movement
from sb3_mapd.madps.plots import plot_sharing_timeline
from sb3_mapd.madps.rule import RuleName, SharingOperation, SharingThresholds, apply_sharing_rule, checked_rule
from sb3_mapd.madps.settings import SETTINGS, START_GROUPS, MADPSSetting, StartName
from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.ppo import MultiAgentPPO
from sb3_mapd.seps.callback import SePSCallback

#: The interval of a MAPD callback that measures only when a round asks.
NEVER = 2**62
#: The callback's scalar settings, as its constructor, its :meth:`MADPSCallback.settings` and a method spec name them.
SETTING_NAMES = (
    "epsilon1",
    "epsilon2",
    "epsilon0",
    "rule",
    "start",
    "round_freq",
    "warmup_timesteps",
    "backoff",
    "max_round_freq",
    "min_movement",
    "setting",
)
#: Of those, the thresholds (held by :attr:`MADPSCallback.thresholds`).
THRESHOLD_NAMES = ("epsilon1", "epsilon2", "epsilon0")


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

    ``MADPSCallback()`` trains the validated setting; pass the model ``sharing="madps"``. Every argument left at
    ``None`` takes the value of ``setting`` (:mod:`sb3_mapd.madps.settings`).

    :param epsilon1: the shallow fusion threshold ε1 (the paper's single hyperparameter).
    :param epsilon2: shallow division threshold; default ``2 * epsilon1``. Must be ``>= 2 * epsilon1``: see
        :class:`sb3_mapd.madps.SharingThresholds` for why the triangle inequality demands it.
    :param epsilon0: deep fusion threshold; default ``epsilon1`` with ``rule="layerwise"`` or ``"clusters"``,
        ``epsilon1 / 2`` (the paper's) with ``rule="paper"``.
    :param rule: ``"layerwise"`` (one change per agent per round in each layer group, deep guard ``epsilon2``, an
        agent with no copy mate closer than the fusion threshold may be re-homed), ``"clusters"`` (the layerwise rule,
        and a shallow copy whose members form two or more clusters at ``epsilon1`` is divided into one copy per cluster)
        or ``"paper"`` (one change per agent per round over both groups); see :mod:`sb3_mapd.madps.rule`.
    :param start: ``"seps_shallow"`` (SePS's clusters in the shallow group before the first update), ``"seps"`` (in
        every group) or ``"model"`` (the model's own start).
    :param round_freq: timesteps between rounds (> 0); ``None``: the setting's steps of every agent × N.
    :param warmup_timesteps: no round before this many timesteps (>= 0; ``None``: the setting's steps of every agent
        × N): with ``init="identical"`` every independent copy starts identical (distance 0), so a round before the
        policies have diverged fuses them all.
    :param backoff: factor (>= 1) by which the interval grows after a round without change; 1 keeps it fixed.
    :param max_round_freq: largest interval reached by backing off, in timesteps (>= ``round_freq``); ``None``: the
        setting's (steps of every agent × N, or ``8 * round_freq``).
    :param min_movement: the agents' mean MAPD from the untrained policy that a round waits for before it applies the
        rule (>= 0; 0: no wait, no check); ``None``: the setting's fraction of ``epsilon1`` (validated: ``epsilon1 / 2``,
        paper: 0).
    :param mapd: a :class:`sb3_mapd.MAPDCallback` to measure with (the callback drives it); ``None`` builds one from
        the setting's window and pooled-set size and ``mapd_kwargs``, measuring only for the rounds.
    :param mapd_kwargs: arguments of the callback's own MAPD callback (``window``, ``n_samples``, ``config``, ...).
    :param seps_kwargs: arguments of the start's :class:`sb3_mapd.seps.SePSCallback` (``pretrain_steps``,
        ``config``); its ``groups`` are the start's.
    :param setting: ``"validated"`` (default) or ``"paper"``, the values of the arguments left at ``None``.
    :param verbose: 1 prints one line per round.
    :raises ValueError: naming the first bad argument and what was expected.
    """

    def __init__(
        self,
        epsilon1: float | None = None,
        epsilon2: float | None = None,
        epsilon0: float | None = None,
        rule: RuleName | None = None,
        start: StartName | None = None,
        round_freq: int | None = None,
        warmup_timesteps: int | None = None,
        backoff: float | None = None,
        max_round_freq: int | None = None,
        min_movement: float | None = None,
        mapd: MAPDCallback | None = None,
        mapd_kwargs: dict[str, Any] | None = None,
        seps_kwargs: dict[str, Any] | None = None,
        setting: str = "validated",
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.setting = checked_choice("setting", setting, tuple(SETTINGS))
        values: MADPSSetting = SETTINGS[self.setting]
        epsilon1 = values.epsilon1 if epsilon1 is None else epsilon1
        self.rule = checked_rule(values.rule if rule is None else rule)
        if epsilon0 is None and self.rule != "paper":
            epsilon0 = epsilon1
        self.thresholds = SharingThresholds(epsilon1, epsilon2, epsilon0)
        self.start = checked_choice("start", values.start if start is None else start, tuple(START_GROUPS))
        self.round_freq = None if round_freq is None else checked_int("round_freq", round_freq)
        self.warmup_timesteps = None if warmup_timesteps is None else checked_int("warmup_timesteps", warmup_timesteps, 0)
        backoff = values.backoff if backoff is None else backoff
        if isinstance(backoff, bool) or not isinstance(backoff, int | float) or not backoff >= 1 or backoff == float("inf"):
            raise ValueError(f"backoff={backoff!r}: expected a finite number >= 1 (1 keeps the interval fixed)")
        self.backoff = float(backoff)
        self.max_round_freq = None if max_round_freq is None else checked_int("max_round_freq", max_round_freq)
        if min_movement is None:
            min_movement = values.movement_fraction * self.thresholds.epsilon1
        self.min_movement = checked_float("min_movement", min_movement, 0.0)
        if self.max_round_freq is not None and self.round_freq is not None and self.max_round_freq < self.round_freq:
            raise ValueError(f"max_round_freq={self.max_round_freq}: expected an integer >= round_freq={self.round_freq}")
        if mapd is not None and not isinstance(mapd, MAPDCallback):
            raise ValueError(f"mapd={mapd!r}: expected a MAPDCallback or None")
        if mapd is not None and mapd_kwargs:
            raise ValueError("pass either mapd= or mapd_kwargs=, not both")
        self._owns_mapd = mapd is None
        if mapd is None:
            own = {"window": values.window, "n_samples": values.n_samples, **(mapd_kwargs or {})}
            mapd = MAPDCallback(**{**own, "measure_freq": NEVER, "log_figure": False})  # measures when a round asks
        self.mapd = mapd
        if seps_kwargs is not None and "groups" in seps_kwargs:
            raise ValueError(f"seps_kwargs={seps_kwargs!r}: the start sets the groups; leave groups out")
        groups = START_GROUPS[self.start]
        self.seps = None if groups is None else SePSCallback(**(seps_kwargs or {}), groups=groups, verbose=verbose)
        self.history: list[MADPSRecord] = []
        #: The movement checks so far: ``(timestep, the agents' mean MAPD from the untrained policy)``.
        self.movement: list[tuple[int, float]] = []
        #: The timestep from which rounds apply the rule (``None``: still waiting for movement).
        self.moved_at: int | None = 0 if self.min_movement == 0 else None
        self._last_round = 0
        self._n_agents: int | None = None  # the model's N, once met (or that of the loaded state)
        # in timesteps, resolved for the model's N in _init_callback
        self._round_freq = self._warmup = self._max_round_freq = self.interval = 0

    @property
    def seps_clusters_kept(self) -> bool:
        """:return: whether the start has run (its clusters are kept: a further ``learn`` runs no second start)"""
        return self.seps is not None and self.seps.clusters is not None

    @property
    def interval_timesteps(self) -> dict[str, int]:
        """:return: the schedule in timesteps for the model's N: ``round_freq``, ``warmup_timesteps``,
        ``max_round_freq`` (0 before the callback has met its model)"""
        return {"round_freq": self._round_freq, "warmup_timesteps": self._warmup, "max_round_freq": self._max_round_freq}

    @classmethod
    def paper(cls, **kwargs: Any) -> MADPSCallback:
        """The paper's setting (ε1 = 0.5, the paper's rule, the model's start; :data:`sb3_mapd.madps.settings.PAPER`).

        :param kwargs: any other argument of :class:`MADPSCallback`, to change one value of the setting
        :return: the callback
        """
        return cls(**kwargs, setting="paper")

    # -- SB3 hooks
    def _init_callback(self) -> None:
        if not isinstance(self.model, MultiAgentPPO):
            raise TypeError(
                f"MADPSCallback needs a sb3_mapd.MultiAgentPPO model, got {type(self.model).__name__}: it restructures "
                "the per-agent layer groups of MultiAgentPolicy"
            )
        values, n_agents = SETTINGS[self.setting], int(self.model.n_agents)
        if self._n_agents is not None and self._n_agents != n_agents and (self.history or self.seps_clusters_kept):
            raise ValueError(f"this MADPSCallback holds the state of {self._n_agents} agents, but the model has {n_agents}")
        self._n_agents = n_agents
        self._round_freq = per_agent_timesteps("round_freq", self.round_freq, values.round_steps, n_agents)
        self._warmup = values.warmup_steps * n_agents if self.warmup_timesteps is None else self.warmup_timesteps
        if self.max_round_freq is not None:
            self._max_round_freq = self.max_round_freq
        elif values.max_round_steps is not None:
            self._max_round_freq = max(values.max_round_steps * n_agents, self._round_freq)
        else:
            self._max_round_freq = 8 * self._round_freq
        if self._max_round_freq < self._round_freq:
            raise ValueError(f"max_round_freq={self._max_round_freq}: expected an integer >= round_freq={self._round_freq}")
        if self.interval == 0:
            self.interval = self._round_freq  # the current interval, grown by backoff while rounds change nothing
        if self.seps is not None:
            self.seps.init_callback(self.model)
        self.mapd.init_callback(self.model)

    def _on_training_start(self) -> None:
        if self.seps is not None:
            self.seps.on_training_start(self.locals, self.globals)  # the start: SePS's clusters, once
        self.mapd.on_training_start(self.locals, self.globals)
        # the schedule follows num_timesteps: a chunked learn(reset_num_timesteps=False) keeps it, a reset restarts it
        if int(self.model.num_timesteps) < self._last_round:
            self._last_round, self.interval = 0, self._round_freq
        self._log_structure()

    def _on_step(self) -> bool:
        self.mapd.update_locals(self.locals)
        return self.mapd.on_step()

    def _on_rollout_start(self) -> None:
        now = int(self.num_timesteps)
        if now - self._last_round >= self.interval and now >= self._warmup and self.mapd.n_stored > 0:
            if self.settled:
                return
            if self.moved_at is None and not self.check_movement():
                self._last_round = now  # the round waits: it changes nothing, and the interval backs off
                self.interval = self._backed_off()
                return
            self.run_round()

    def _backed_off(self) -> int:
        """:return: the interval after a round that changes nothing (grown by ``backoff``, up to ``max_round_freq``)"""
        return min(int(self.interval * self.backoff), self._max_round_freq)

    @property
    def settled(self) -> bool:
        """:return: whether every agent shares one shallow and one deep copy: MAPD between them is then 0, so no
        round can change anything, and none is run (nor measured) any more"""
        sharing = self.model.policy.sharing
        return sharing.n_copies("shallow") == 1 and sharing.n_copies("deep") == 1

    # -- the wait for movement
    def check_movement(self) -> bool:
        """Measure how far the agents have moved from the untrained policy; record and log it.

        :return: whether the mean movement has reached ``min_movement`` (then rounds apply the rule from now on)
        """
        now = int(self.num_timesteps)
        movement = float(policy_movement(self.mapd, self.model.policy, seed=len(self.movement)).mean())
        self.movement.append((now, movement))
        if movement >= self.min_movement:
            self.moved_at = now
        self.logger.record("madps/movement", movement)
        if self.verbose >= 1:
            state = "rounds apply the rule from now on" if self.moved_at is not None else "the round waits"
            needed = f"{self.min_movement:g} needed"
            print(f"MADPS at {now}: mean movement from the untrained policy {movement:.4f} ({needed}): {state}")
        return self.moved_at is not None

    def _on_rollout_end(self) -> None:
        self.mapd.update_locals(self.locals)
        self.mapd.on_rollout_end()  # a MAPD callback of its own schedule measures (the callback's own never does)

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
        self.interval = self._round_freq if decision.changed else self._backed_off()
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
    def settings(self) -> dict[str, Any]:
        """:return: the constructor's arguments, JSON-ready (intervals as given: ``None`` scales with N again)."""
        return {
            **{name: getattr(self.thresholds if name in THRESHOLD_NAMES else self, name) for name in SETTING_NAMES},
            "seps_kwargs": None
            if self.seps is None
            else {"pretrain_steps": self.seps.pretrain_steps, "config": self.seps.settings()["config"]},
            "verbose": self.verbose,
        }

    def save(self, path: str | Path) -> Path:
        """Write everything needed to continue training with the same schedule to ``<path>.npz`` (no pickles).

        The archive holds the settings (``settings``, JSON), the number of agents (``n_agents``), the rounds
        (``timesteps [R]``, ``matrices [R, N, N]``, ``shallow [R, N]``, ``deep [R, N]``, ``changes [R]``,
        ``operations``), the current interval, the MAPD callback (settings, window and measurements under ``mapd_*``)
        and the start's clusters (``seps_*``). The file is written to a temporary file of the same folder and renamed
        into place: it is whole or absent.

        :param path: output path (``.npz`` added if missing)
        :return: the file written
        :raises ValueError: before the callback has met a model (at the start of ``learn``) or been loaded: there is no
            schedule to save yet
        """
        path = _npz_path(path)
        if self._n_agents is None:
            raise ValueError(
                f"cannot save the MADPSCallback to {str(path)!r}: it has not met a model yet (its schedule starts with "
                "learn(); save it during or after training)"
            )
        operations = [[list(op) for op in r.operations] for r in self.history]  # the rule's operations hold plain ints
        arrays = {
            "settings": np.asarray(json.dumps(self.settings())),
            "n_agents": np.asarray(self._n_agents, dtype=np.int64),
            "last_round": np.asarray(self._last_round, dtype=np.int64),
            "interval": np.asarray(self.interval, dtype=np.int64),
            "operations": np.asarray(json.dumps(operations)),
            "movement_timesteps": np.asarray([t for t, _ in self.movement], dtype=np.int64),
            "movement_means": np.asarray([m for _, m in self.movement], dtype=np.float64),
            "moved_at": np.asarray(-1 if self.moved_at is None else self.moved_at, dtype=np.int64),
            **self._history_arrays(),
            "mapd_settings": np.asarray(json.dumps(self.mapd.settings())),
            **{f"mapd_{key}": value for key, value in self.mapd.state_arrays().items()},
        }
        if self.seps is not None and self.seps.clusters is not None:
            arrays["seps_clusters"] = self.seps.clusters
        return atomic_savez(path, compressed=True, **arrays)

    @classmethod
    def load(cls, path: str | Path, n_agents: int | None = None, **mapd_overrides: Any) -> MADPSCallback:
        """The callback written by :meth:`save`: same settings, rounds, interval, MAPD window and start's clusters.

        Every entry is checked (types, shapes, ranges, the agents of every round against ``n_agents``) before
        anything is built, so that a damaged or foreign file fails here, with one line, and not inside ``learn``.

        :param path: the ``.npz`` file (or its path without suffix)
        :param n_agents: the agents of the model the callback will drive; ``None`` skips that check (it is made
            again when training starts)
        :param mapd_overrides: arguments of the MAPD callback to use instead of the saved ones (a function it was
            given, ``features_fn=`` or ``customized=``, must be given again)
        :return: the callback, to pass to ``learn(..., reset_num_timesteps=False)`` of the loaded model
        :raises StateFileError: (a ``ValueError``) naming the file and what is wrong with it
        """
        path = _npz_path(path)
        state = read_npz(path, KIND)
        if "last_round" not in state or "mapd_settings" not in state:
            raise StateFileError(f"{str(path)!r} is not a MADPSCallback file (written by MADPSCallback.save)")
        settings = json_entry(state, "settings", path, KIND, dict)
        operations = json_entry(state, "operations", path, KIND, list)
        last_round = int_entry(state, "last_round", path, 0)
        interval = int_entry(state, "interval", path, 1)
        timesteps = array_entry(state, "timesteps", path, "iu", (None,))
        rounds = timesteps.shape[0]
        saved_n = int_entry(state, "n_agents", path, 1, default=0) or None  # files of earlier versions have none
        if saved_n is None and rounds:
            saved_n = int(state["matrices"].shape[-1]) if "matrices" in state else None
        if n_agents is not None and saved_n is not None and saved_n != n_agents:
            raise StateFileError(f"{str(path)!r} holds the MADPS state of {saved_n} agents, but the model has {n_agents}")
        n = saved_n if saved_n is not None else 0
        matrices = array_entry(state, "matrices", path, "f", (rounds, n, n))
        assignments = {group: array_entry(state, group, path, "iu", (rounds, n)) for group in ("shallow", "deep")}
        if (timesteps < 0).any() or (np.diff(timesteps) < 0).any():
            raise StateFileError(f"{str(path)!r}: the rounds' timesteps {timesteps.tolist()} must be >= 0 and in order")
        if not np.isfinite(matrices).all() or (matrices < 0).any():
            raise StateFileError(f"{str(path)!r}: the rounds' distance matrices must hold finite distances >= 0")
        for group, values in assignments.items():
            if ((values < 0) | (values >= max(n, 1))).any():
                raise StateFileError(f"{str(path)!r}: the {group} assignments must name copies 0 to {n - 1}")
        history_operations = _checked_operations(operations, rounds, n, path)
        try:
            mapd = MAPDCallback(**{**json_entry(state, "mapd_settings", path, KIND, dict), **mapd_overrides})
        except (TypeError, ValueError) as error:
            raise StateFileError(f"{str(path)!r}: its MAPD settings are refused: {one_line(error, 300)}") from None
        mapd_state = {k[len("mapd_") :]: v for k, v in state.items() if k.startswith("mapd_") and k != "mapd_settings"}
        mapd.restore_state(mapd_state, source=f"{str(path)!r} (mapd_*)", n_agents=saved_n)
        try:
            callback = cls(**settings, mapd=mapd)
        except (TypeError, ValueError) as error:
            raise StateFileError(f"{str(path)!r}: its settings are refused: {one_line(error, 300)}") from None
        if callback.seps is not None and "seps_clusters" in state:
            clusters = array_entry(state, "seps_clusters", path, "iu", (saved_n,))
            if ((clusters < 0) | (clusters >= clusters.shape[0])).any():
                raise StateFileError(f"{str(path)!r}: seps_clusters={clusters.tolist()}: expected clusters 0 to N - 1")
            callback.seps.clusters = clusters.astype(np.int64)  # the start ran: not again
        callback._n_agents = saved_n
        callback._last_round = last_round
        callback.interval = interval
        callback.history = [
            MADPSRecord(int(t), np.asarray(m, dtype=np.float64), sh.astype(np.int64), dp.astype(np.int64), ops)
            for t, m, sh, dp, ops in zip(timesteps, matrices, assignments["shallow"], assignments["deep"], history_operations)
        ]
        callback.movement, moved_at = _checked_movement(state, path, callback.history)
        callback.moved_at = 0 if callback.min_movement == 0 else moved_at
        return callback

    def _history_arrays(self) -> dict[str, np.ndarray]:
        n = self.history[0].matrix.shape[0] if self.history else (self._n_agents or 0)
        rounds = len(self.history)
        return {
            "timesteps": np.asarray([r.timestep for r in self.history], dtype=np.int64),
            "matrices": np.asarray([r.matrix for r in self.history], dtype=np.float64).reshape(rounds, n, n),
            "shallow": np.asarray([r.shallow for r in self.history], dtype=np.int64).reshape(rounds, n),
            "deep": np.asarray([r.deep for r in self.history], dtype=np.int64).reshape(rounds, n),
            "changes": np.asarray([len(r.operations) for r in self.history], dtype=np.int64),
        }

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


#: What :meth:`MADPSCallback.load` calls the file in its errors.
KIND = "MADPSCallback state"


def _npz_path(path: str | Path) -> Path:
    path = Path(path)
    return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")


def _checked_movement(
    state: dict[str, np.ndarray], path: Path, history: list[MADPSRecord]
) -> tuple[list[tuple[int, float]], int | None]:
    """The movement checks and ``moved_at`` of a state file, checked (a file of an earlier version, which has none,
    counts as moved at its first round if it has one).

    :raises StateFileError: for checks of unequal lengths, negative or unordered timesteps, or distances that are not
        finite and >= 0, or ``moved_at`` below -1
    """
    if "moved_at" not in state:
        return [], history[0].timestep if history else None
    timesteps = array_entry(state, "movement_timesteps", path, "iu", (None,))
    means = array_entry(state, "movement_means", path, "f", (timesteps.shape[0],))
    moved_at = int_entry(state, "moved_at", path, -1)
    if (timesteps < 0).any() or (np.diff(timesteps) < 0).any() or not np.isfinite(means).all() or (means < 0).any():
        raise StateFileError(f"{str(path)!r}: the movement checks must have timesteps >= 0 in order and finite distances >= 0")
    checks = [(int(t), float(m)) for t, m in zip(timesteps, means)]
    return checks, None if moved_at == -1 else moved_at


def _checked_operations(operations: list, rounds: int, n_agents: int, path: Path) -> list[tuple[SharingOperation, ...]]:
    """The rounds' operations of a state file as :class:`SharingOperation` tuples, each checked.

    :raises StateFileError: if there is not one list per round, or an operation is not ``[kind, group, agent, copy]``
        with a known kind and group, an agent below ``n_agents`` and a copy >= 0
    """
    if len(operations) != rounds or not all(isinstance(ops, list) for ops in operations):
        raise StateFileError(f"{str(path)!r}: 'operations' must hold one list per round ({rounds}), got {len(operations)}")
    result = []
    for ops in operations:
        checked = []
        for op in ops:
            valid = isinstance(op, list) and len(op) == 4 and op[0] in ("divide", "fuse") and op[1] in ("shallow", "deep")
            valid = valid and all(isinstance(v, int) and not isinstance(v, bool) for v in op[2:]) and op[3] >= 0
            if not valid or not 0 <= op[2] < n_agents:
                text = json.dumps(op)[:80]
                raise StateFileError(
                    f"{str(path)!r}: operation {text} is not [divide|fuse, shallow|deep, agent < {n_agents}, copy >= 0]"
                )
            checked.append(SharingOperation(*op))
        result.append(tuple(checked))
    return result
