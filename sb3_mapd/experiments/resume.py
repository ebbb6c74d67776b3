"""Resume points of a comparison run: a run killed in the middle continues from its last resume point.

A run of :func:`sb3_mapd.experiments.runs.run_one` with ``resume=True`` writes, every ``1 /`` :data:`RESUME_POINTS`
of its budget (at the first rollout start after each multiple, after any MADPS round due then), everything it needs
to go on: the model, the state of its MADPS, SePS and MAPD callbacks (their own ``save``), the training curve so far
and the training seconds, into a new folder ``<run_dir>/resume/<timesteps>``, and then ``latest.json``, the one
file that names the point (written last and atomically: a point is used only once it is whole). Older points are
removed once the new one is named.

A run that starts and finds ``latest.json`` whose key (method, scenario, seed, budget, env options) is its own
continues from there: ``learn(budget - timesteps, reset_num_timesteps=False)``, so the learning-rate schedule and
the MADPS schedule go on where they were. What is not restored: the env copies (their episodes start again), the
random-number streams and the rolling episode statistics, so a resumed run is a run of the same setting, not the
same floats as one without the kill; its record names the points it resumed from (``resumed_at``). A point of
another key, or a damaged one, is reported in one line and the run starts from the beginning.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

from sb3_mapd.common.files import StateFileError, atomic_write, atomic_write_text
from sb3_mapd.madps.callback import MADPSCallback
from sb3_mapd.mapd.callback import MAPDCallback
from sb3_mapd.ppo import MultiAgentPPO
from sb3_mapd.seps.callback import SePSCallback

#: Resume points per run (every tenth of the budget).
RESUME_POINTS = 10
#: The callbacks whose state is saved beside a model (a resume point, a checkpoint of ``train``), by the name of their
#: state file.
STATEFUL: dict[str, type] = {"madps": MADPSCallback, "mapd": MAPDCallback, "seps": SePSCallback}
#: The file that names the current resume point.
LATEST = "latest.json"


def stateful_indices(callbacks: Sequence[BaseCallback]) -> dict[str, int]:
    """:return: the index in ``callbacks`` of the first callback of every kind of :data:`STATEFUL`, by kind"""
    found: dict[str, int] = {}
    for index, callback in enumerate(callbacks):
        for kind, cls in STATEFUL.items():
            if isinstance(callback, cls) and kind not in found:
                found[kind] = index
    return found


class ResumePoints(BaseCallback):
    """Write a resume point every ``save_freq`` timesteps (see the module's docstring).

    :param folder: ``<run_dir>/resume``
    :param save_freq: timesteps between points (> 0)
    :param key: what defines the run (compared when a run resumes)
    :param callbacks: the run's callbacks (the stateful ones are saved)
    :param monitor: the run's return monitor (its rows and its training seconds are saved)
    :param resumed_at: the timesteps the run resumed at so far
    :param cpu_seconds_before: the run's CPU seconds before this ``learn`` (a resumed run's)
    """

    def __init__(
        self,
        folder: Path,
        save_freq: int,
        key: Mapping[str, Any],
        callbacks: Sequence[BaseCallback],
        monitor: Any,
        resumed_at: Sequence[int] = (),
        cpu_seconds_before: float = 0.0,
    ):
        super().__init__()
        self.folder, self.save_freq, self.key, self.callbacks = folder, save_freq, dict(key), list(callbacks)
        self.monitor, self.resumed_at, self.cpu_seconds_before = monitor, list(resumed_at), cpu_seconds_before
        self._next = save_freq
        self._cpu_start = time.process_time()

    def _on_training_start(self) -> None:
        self._next = (int(self.model.num_timesteps) // self.save_freq + 1) * self.save_freq
        self._cpu_start = time.process_time()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        now = int(self.model.num_timesteps)
        if now < self._next:
            return
        self._next = (now // self.save_freq + 1) * self.save_freq
        try:
            self.write(now)
        except (OSError, ValueError) as error:  # a full disk: the run goes on, with the last point it has
            print(f"resume point at {now} timesteps not written ({error}); training goes on", file=sys.stderr, flush=True)

    def write(self, now: int) -> Path:
        """Write the point of timestep ``now`` and name it in ``latest.json``; remove the older points.

        :return: the point's folder
        """
        point = self.folder / str(now)
        if point.exists():
            shutil.rmtree(point)
        atomic_write(point / "model.zip", self.model.save)
        states = {}
        for kind, index in stateful_indices(self.callbacks).items():
            try:
                states[kind] = Path(self.callbacks[index].save(point / f"{kind}_state")).name
            except ValueError:  # a callback that has not met the model yet has nothing to continue
                continue
        progress = {
            "key": self.key,
            "num_timesteps": now,
            "states": states,
            "curve": self.monitor.rows,
            "win_curve": self.monitor.win_rows,
            "train_seconds": self.monitor.elapsed(),
            "cpu_seconds": self.cpu_seconds_before + time.process_time() - self._cpu_start,
            "resumed_at": self.resumed_at,
        }
        atomic_write_text(point / "progress.json", json.dumps(progress))
        atomic_write_text(self.folder / LATEST, json.dumps({"point": point.name}))
        for other in self.folder.iterdir():
            if other.is_dir() and other.name != point.name:
                shutil.rmtree(other, ignore_errors=True)
        return point


def read_resume_point(folder: Path, key: Mapping[str, Any]) -> dict[str, Any] | None:
    """The resume point named in ``<folder>/latest.json`` if it is whole and of ``key``, else ``None`` (a point of
    another key or a damaged one is reported in one line).

    :return: the point's ``progress.json``, with ``folder`` (its folder) added
    """
    latest = folder / LATEST
    if not latest.is_file():
        return None
    try:
        point = folder / str(json.loads(latest.read_text(encoding="utf-8"))["point"])
        progress = json.loads((point / "progress.json").read_text(encoding="utf-8"))
        if not isinstance(progress, dict) or not isinstance(progress.get("num_timesteps"), int):
            raise ValueError("progress.json is not a resume point")
    except (OSError, ValueError, KeyError, TypeError) as error:
        print(f"warning: resume point in {str(folder)!r} is damaged ({error}): the run starts again", file=sys.stderr)
        return None
    if progress.get("key") != json.loads(json.dumps(dict(key))):
        print(f"warning: resume point in {str(folder)!r} is of another run: the run starts again", file=sys.stderr)
        return None
    progress["folder"] = point
    return progress


def resume_run(
    progress: Mapping[str, Any], env: Any, callbacks: list[BaseCallback], n_agents: int
) -> tuple[MultiAgentPPO, list[BaseCallback]] | None:
    """The model and the callbacks of a resume point (the config's stateful callbacks replaced by the saved ones).

    :return: ``None`` (reported in one line) if a file of the point cannot be read
    """
    point: Path = progress["folder"]
    result = list(callbacks)
    try:
        for kind, index in stateful_indices(callbacks).items():
            name = progress["states"].get(kind)
            if name is not None:
                result[index] = STATEFUL[kind].load(point / name, n_agents=n_agents)
        model = MultiAgentPPO.load(point / "model.zip", env=env)
    except (OSError, ValueError, StateFileError) as error:
        print(f"warning: resume point {str(point)!r} cannot be read ({error}): the run starts again", file=sys.stderr)
        return None
    return model, result
