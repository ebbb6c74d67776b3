"""Run a comparison of sharing methods on one scenario: every (method, seed) run in its own process, cached.

:func:`run_comparison` checks every method spec first (nothing starts on a bad one), reads finished runs from the
cache folder, runs the rest ``jobs`` at a time in spawned processes with one torch thread each (seed-major, so that
the machine's load falls on all methods alike), stores each record as it finishes, and writes the scenario's tables
and figures (:func:`sb3_mapd.experiments.report.write_scenario_report`). Interrupted and started again with the same
arguments, it runs only what is missing.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from sb3_mapd.common.validation import checked_choice, checked_int
from sb3_mapd.envs.make import check_env_name, env_folder_name, make_vec_env
from sb3_mapd.experiments.bounded import shown
from sb3_mapd.experiments.report import write_scenario_report
from sb3_mapd.experiments.runs import RunCache, read_record, reevaluate_run, run_one
from sb3_mapd.experiments.specs import build_config, parse_method
from sb3_mapd.experiments.zoo import ConfigError

#: Where the runs of a comparison execute.
BACKENDS = ("local", "ray")
#: Ray's own retries of a task whose worker or node died (a preempted node, a killed worker process).
RAY_RETRIES = 2
#: Submissions of a run, beyond its first, after its task was cancelled or its worker died past Ray's own retries;
#: records are stored once per run whatever the attempts.
RAY_RESUBMITS = 2

#: Seconds to wait for a Ray cluster's address to accept a connection before giving up (Ray itself retries for
#: minutes).
RAY_CONNECT_TIMEOUT = 10.0

#: Methods of the paper's comparison (§6).
DEFAULT_METHODS = ("nps", "fps", "fps_id", "seps", "madps")


def check_comparison(
    scenario: str, methods: Sequence[str], timesteps: int | None, env_kwargs: Mapping[str, Any] | None = None
) -> None:
    """Build every method's run configuration once, and the env with ``env_kwargs`` once, so that a bad scenario, env
    option or spec fails before any run.

    :raises ConfigError: naming the bad scenario, env option, method or value.
    """
    try:
        check_env_name(scenario)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    if env_kwargs:
        if not isinstance(env_kwargs, Mapping):
            raise ConfigError(f"env_kwargs={shown(env_kwargs)}: expected a mapping of env options")
        try:
            make_vec_env(scenario, n_envs=1, seed=0, monitor=False, **env_kwargs).close()
        except (ValueError, TypeError) as error:
            raise ConfigError(f"env_kwargs {dict(env_kwargs)} on {scenario}: {error}") from None
    if not methods:
        raise ConfigError("methods: expected at least one method")
    if len(set(methods)) != len(methods):
        raise ConfigError(f"methods {' '.join(methods)}: a method is listed twice")
    for method in methods:
        try:
            algo, overrides = parse_method(method)
            build_config(algo, overrides, scenario, timesteps)
        except (ValueError, TypeError) as error:
            raise ConfigError(f"method {shown(method)} on {scenario}: {error}") from None


def run_comparison(
    scenario: str,
    methods: Sequence[str] = DEFAULT_METHODS,
    seeds: int = 3,
    first_seed: int = 0,
    timesteps: int | None = None,
    jobs: int = 2,
    eval_episodes: int = 32,
    out: str | Path | None = None,
    runs_dir: str | Path = "runs/compare",
    rerun: bool = False,
    focus: str | None = None,
    verbose: int = 1,
    backend: str = "local",
    address: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Train (or read from the cache) every (method, seed) run and write the scenario report.

    :param scenario: colored spread scenario name or SMAX map ``smax:<map>``.
    :param methods: method specs (:func:`sb3_mapd.experiments.parse_method`).
    :param seeds: runs per method.
    :param first_seed: seeds are ``first_seed, first_seed + 1, ...``.
    :param timesteps: budget in agent-steps per run (``None``: each zoo config's).
    :param jobs: runs in parallel.
    :param eval_episodes: episodes of each run's final evaluation.
    :param out: folder of the report and of the run cache (``<out>/runs``); default ``runs/compare/<scenario>`` (a SMAX
        map's ``:`` written ``_``).
    :param runs_dir: folder of the models and raw per-run files.
    :param rerun: ignore cached records and resume points and run everything again (otherwise a run killed in the
        middle continues from its last resume point, :mod:`sb3_mapd.experiments.resume`).
    :param focus: the method whose probability of improvement is reported (default: the first MADPS spec).
    :param verbose: 1 prints a line per finished run and the table.
    :param backend: ``"local"`` (a process pool of ``jobs`` processes) or ``"ray"`` (one Ray task per run with one CPU;
        needs ``pip install 'sb3_mapd[ray]'``). Both store the same records and write the same report.
    :param address: with ``backend="ray"``: the cluster to join (``"auto"`` for a running one); ``None`` starts a local
        Ray with ``jobs`` CPUs.
    :param env_kwargs: env options of every run (e.g. ``{"landmark_distance_obs": "own"}``), on top of each zoo config's
        ``env_kwargs``. A cache folder holds runs of one scenario and one set of options: ``out`` with runs of another
        scenario or other options is refused. A cached run is used only if its scenario, env options, method, budget,
        seed and evaluation episodes all match; one that differs in its evaluation episodes alone is evaluated again
        from its model in ``runs_dir`` (nothing is trained; the record lists the evaluations it replaces), and trained
        again only when that model is missing. A damaged cache file is named in a warning and its run is run again.
    :return: the run records, in method then seed order.
    """
    seeds = checked_int("seeds", seeds)
    first_seed = checked_int("first_seed", first_seed, minimum=0)
    jobs = checked_int("jobs", jobs)
    eval_episodes = checked_int("eval_episodes", eval_episodes)
    if timesteps is not None:
        timesteps = checked_int("timesteps", timesteps)
    methods = list(methods)
    checked_choice("backend", backend, BACKENDS)
    if backend == "ray":
        check_ray_address(address)
    check_comparison(scenario, methods, timesteps, env_kwargs)
    env_kwargs = dict(env_kwargs or {})
    out = Path(out) if out is not None else Path("runs") / "compare" / env_folder_name(scenario)
    cache = RunCache(out / "runs")
    cache.check_folder(scenario, env_kwargs)
    records: list[dict[str, Any]] = []
    todo: list[tuple[str, int]] = []
    for seed in range(first_seed, first_seed + seeds):
        for method in methods:
            stored = None
            if not rerun:
                stored = cache.get(method, seed, timesteps, eval_episodes, scenario=scenario, env_kwargs=env_kwargs)
                if stored is None:  # trained before, evaluated with other episodes: evaluated again if its model is kept
                    request = (method, seed, timesteps, eval_episodes, scenario, env_kwargs)
                    stored = _reevaluated(cache, *request, runs_dir, verbose)
            if stored is not None:
                records.append(stored)
            else:
                todo.append((method, seed))
    rewritten = {cache.path(method, seed) for method, seed in todo}
    for path, reason in cache.damaged.items():
        then = "its run is run again and the file replaced" if path in rewritten else "the file is left out of the report"
        print(f"warning: {reason}: {then}", file=sys.stderr, flush=True)
    if verbose and records:
        print(f"{len(records)} runs read from {cache.folder}, {len(todo)} to run", flush=True)
    # every run writes resume points and continues from its last one (not with rerun: then every run starts again)
    arguments = [
        (method, scenario, seed, timesteps, eval_episodes, str(runs_dir), (), env_kwargs, not rerun) for method, seed in todo
    ]
    finished = _run_on_ray(arguments, jobs, address) if backend == "ray" else _run_locally(arguments, jobs)
    for record in finished:
        cache.put(record)
        records.append(record)
        if verbose:
            win_rate = f", win rate {record['win_rate']:.3f}" if "win_rate" in record else ""
            print(
                f"done {record['method']} s{record['seed']}: eval {record['eval_mean_return']:.2f}{win_rate}, "
                f"{record['agent_steps_per_cpu_second']:.0f} agent-steps per CPU-s, copies {record['copies']}",
                flush=True,
            )
    records.sort(key=lambda r: (methods.index(r["method"]), r["seed"]))
    # the report covers every run cached for the scenario, so an invocation with other methods adds to the table
    have = {(r["method"], r["seed"]) for r in records}
    cached = [
        r
        for r in cache.records()
        if r["budget"] == timesteps and r["eval_episodes_requested"] == eval_episodes and (r["method"], r["seed"]) not in have
    ]
    others = sorted({r["method"] for r in cached} - set(methods))
    report = records + cached  # the other seeds of these methods too: --first-seed adds a seed to the table
    table = write_scenario_report(report, methods + others, scenario, out, focus)
    if verbose:
        print(table)
    return records


def _reevaluated(
    cache: RunCache,
    method: str,
    seed: int,
    timesteps: int | None,
    eval_episodes: int,
    scenario: str,
    env_kwargs: Mapping[str, Any],
    runs_dir: str | Path,
    verbose: int,
) -> dict[str, Any] | None:
    """A cached run evaluated with other episodes than asked: evaluated again from its saved model and stored.

    :return: its new record, or ``None`` when there is no such run or its model is not in ``runs_dir`` (it is then
        trained again).
    """
    trained = cache.get_trained(method, seed, timesteps, scenario=scenario, env_kwargs=env_kwargs)
    if trained is None:
        return None
    record = reevaluate_run(trained, runs_dir, eval_episodes)
    if record is None:
        return None
    cache.put(record)
    if verbose:
        print(
            f"re-evaluated {method} s{seed} from its model: {record['eval_episodes']} episodes "
            f"({trained['eval_episodes']} before), eval {record['eval_mean_return']:.2f} "
            f"({trained['eval_mean_return']:.2f} before)",
            flush=True,
        )
    return record


def check_ray_address(address: str | None, timeout: float = RAY_CONNECT_TIMEOUT) -> None:
    """Check that something accepts a connection at a Ray cluster's address within ``timeout`` seconds.

    ``None`` (a local Ray is started) passes; ``"auto"`` is checked at the address it stands for (``RAY_ADDRESS``
    or the cluster last started on this machine) when there is one. A port that accepts connections but is no Ray
    cluster is left to Ray's own error.

    :param address: ``host:port``, ``ray://host:port``, ``"auto"`` or ``None``.
    :param timeout: seconds to wait for the connection.
    :raises ConfigError: on an address that is not ``host:port``, or where nothing answers in time.
    """
    import socket

    if address is None:
        return
    if not isinstance(address, str):
        raise ConfigError(f"address={shown(address)}: expected host:port, ray://host:port or 'auto'")
    target = address
    if address == "auto":
        target = os.environ.get("RAY_ADDRESS") or _last_ray_address()
        if target is None or target == "auto":
            return  # Ray says at once that no cluster is running
    host, sep, port = target.removeprefix("ray://").rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"address={shown(target)}: expected host:port, ray://host:port or 'auto'")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as error:
        reason = "timed out" if isinstance(error, TimeoutError) else (error.strerror or type(error).__name__)
        raise ConfigError(
            f"address={shown(target)}: no Ray cluster answers there within {timeout:g} s ({reason}); start one with "
            "'ray start --head' or give the address of a running one"
        ) from None


def _last_ray_address() -> str | None:
    """The address of the Ray cluster last started on this machine (what ``address="auto"`` joins), or ``None``."""
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except ImportError:
        return None
    try:
        return canonicalize_bootstrap_address("auto")
    except (ValueError, ConnectionError, OSError):
        return None


def _run_locally(arguments: list[tuple], jobs: int) -> Iterator[dict[str, Any]]:
    """Run records as they finish, from a pool of spawned processes."""
    if not arguments:
        return
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        for future in as_completed([pool.submit(run_one, *args) for args in arguments]):
            yield future.result()


def _run_on_ray(arguments: list[tuple], jobs: int, address: str | None) -> Iterator[dict[str, Any]]:
    """Run records as they finish, one Ray task (one CPU) per run, each run's record yielded once.

    Ray retries a task whose worker or node dies (:data:`RAY_RETRIES` times); a task that is cancelled (which Ray never
    retries) or whose worker died past those retries is submitted again, :data:`RAY_RESUBMITS` times at most. A run
    that raises is not retried: the same seed would fail the same way.
    """
    if not arguments:
        return
    try:
        import ray
        from ray.exceptions import NodeDiedError, ObjectLostError, TaskCancelledError, WorkerCrashedError
    except ImportError:
        raise ConfigError("the ray backend needs Ray: pip install 'sb3_mapd[ray]'") from None
    stopped = (TaskCancelledError, WorkerCrashedError, NodeDiedError, ObjectLostError)
    started = not ray.is_initialized()
    if started:
        check_ray_address(address)  # Ray retries a dead address for minutes
    if started:
        local = {"num_cpus": jobs, "object_store_memory": 200 * 2**20} if address is None else {}
        ray.init(address=address, include_dashboard=False, log_to_driver=False, **local)
    runs: dict[Any, tuple] = {}  # pending task -> its run's arguments
    try:
        task = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(run_one)
        runs.update({task.remote(*args): args for args in arguments})
        resubmits: dict[tuple[str, int], int] = {}  # (method, seed) -> submissions after the first
        while runs:
            (done,), _ = ray.wait(list(runs), num_returns=1)
            args = runs.pop(done)
            try:
                record = ray.get(done)
            except stopped as error:
                key = (args[0], args[2])
                resubmits[key] = resubmits.get(key, 0) + 1
                if resubmits[key] > RAY_RESUBMITS:
                    raise RuntimeError(
                        f"run {args[0]} s{args[2]} on {args[1]} was stopped {resubmits[key]} times, last by "
                        f"{type(error).__name__}; finished runs are cached: the same command again resumes"
                    ) from error
                runs[task.remote(*args)] = args
                continue
            yield record
    finally:
        for pending in runs:  # a run failed or the caller stopped early: free the cluster of the others
            ray.cancel(pending, force=True)
        if started:
            ray.shutdown()


def load_records(out: str | Path) -> list[dict[str, Any]]:
    """Every cached run record under ``<out>/runs``.

    :raises DamagedRecordError: naming the first file that is not a run record, and what is wrong with it.
    """
    return [read_record(path) for path in sorted((Path(out) / "runs").glob("*.json"))]
