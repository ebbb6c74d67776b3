"""The one place where sb3_mapd prepares JAX before importing it, and imports the optional SMAX dependency.

JAX is only needed for the SMAX environments (``pip install sb3_mapd[smax]``); nothing else in sb3_mapd imports
it. :func:`configure_jax` (called by :func:`import_smax`) is the only place that imports it. On its first call,
*before* ``jax`` is imported, it applies the CPU thread settings below, so that JAX does not take every core away
from torch in the same process:

- ``XLA_FLAGS`` gets ``--xla_cpu_multi_thread_eigen=false`` (single-threaded Eigen kernels: matrix products and
  convolutions) unless the variable already sets that flag. Flags already in ``XLA_FLAGS`` are kept as they are;
  an unknown ``--flag`` makes XLA abort the process, so nothing else is added. (The often quoted
  ``intra_op_parallelism_threads=1`` is not an XLA flag and has no effect in this jaxlib.)
- ``SB3_MAPD_JAX_THREADS`` (default ``1``) caps the threads of XLA's CPU runtime pool. XLA sizes that pool from the
  CPUs the creating thread may run on, and no flag or option of this jaxlib sets it; so the calling thread is
  restricted to the first ``SB3_MAPD_JAX_THREADS`` of its CPUs while JAX creates its CPU client and runs one tiny
  computation, and then every thread, old or new, gets its CPU set back (nothing stays pinned). ``0`` leaves JAX
  alone (its pool then has one thread per CPU). Without ``os.sched_setaffinity`` (macOS, Windows), or when JAX
  already ran a computation in this process before the first :func:`import_smax`, the cap is not applied.

Both are defaults: a user's ``XLA_FLAGS`` and ``SB3_MAPD_JAX_THREADS``, set before the first SMAX env is built,
win. :func:`jax_thread_settings` reports what was applied. To use them in code of your own that imports JAX in
the same process, call :func:`configure_jax` before the first ``import jax``.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
from collections.abc import Iterator
from types import ModuleType
from typing import Any

SMAX_INSTALL_HINT = "pip install sb3_mapd[smax]"
"""The install command named by the error raised when JaxMARL is missing."""

DEFAULT_XLA_FLAGS: tuple[str, ...] = ("--xla_cpu_multi_thread_eigen=false",)
"""XLA flags added to ``XLA_FLAGS`` (each unless the variable already sets it) before JAX is imported."""

THREADS_VARIABLE = "SB3_MAPD_JAX_THREADS"
"""Environment variable: the number of threads of XLA's CPU runtime pool (``0``: JAX's default)."""

DEFAULT_THREADS = 1
"""Threads of XLA's CPU runtime pool unless :data:`THREADS_VARIABLE` says otherwise."""

_settings: dict[str, Any] | None = None


class MissingSMAXDependencyError(ImportError):
    """JaxMARL (the ``smax`` extra) is not installed."""


def jax_thread_settings() -> dict[str, Any] | None:
    """:return: what the first :func:`configure_jax` applied (``xla_flags``, ``threads``, ``thread_cap_applied``),
    or ``None`` before it ran
    """
    return None if _settings is None else dict(_settings)


def requested_threads() -> int:
    """:return: the thread count from :data:`THREADS_VARIABLE`, or :data:`DEFAULT_THREADS` when it is unset
    :raises ValueError: if the variable is not a non-negative integer
    """
    raw = os.environ.get(THREADS_VARIABLE)
    if raw is None or raw.strip() == "":
        return DEFAULT_THREADS
    try:
        value = int(raw)
    except ValueError:
        value = -1
    if value < 0:
        raise ValueError(f"{THREADS_VARIABLE}={raw!r}: expected a non-negative integer (0 leaves JAX's thread pool alone)")
    return value


def _add_xla_flags() -> str:
    """Add :data:`DEFAULT_XLA_FLAGS` to ``XLA_FLAGS``, each unless the variable already sets it.

    :return: the resulting ``XLA_FLAGS``
    """
    current = os.environ.get("XLA_FLAGS", "")
    present = {token.split("=", 1)[0] for token in current.split()}
    added = [flag for flag in DEFAULT_XLA_FLAGS if flag.split("=", 1)[0] not in present]
    if added:
        os.environ["XLA_FLAGS"] = " ".join([*current.split(), *added])
    return os.environ.get("XLA_FLAGS", "")


def _jax_has_run() -> bool:
    """:return: whether JAX is imported and has already created a backend in this process"""
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(getattr(xla_bridge, "_backends", {}))
    except ImportError:  # a JAX without that private module: assume the worst
        return True


def _thread_ids() -> set[int]:
    try:
        return {int(tid) for tid in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _start_jax_with_thread_cap(threads: int) -> bool:
    """Import JAX and run one computation with the calling thread restricted to ``threads`` CPUs, then give every
    thread of the process its CPU set back.

    :return: whether the cap was applied
    """
    if threads == 0 or not hasattr(os, "sched_setaffinity") or _jax_has_run():
        import jax  # noqa: F401

        return False
    original = os.sched_getaffinity(0)
    if len(original) <= threads:
        import jax  # noqa: F401

        return False
    before = _thread_ids()
    os.sched_setaffinity(0, set(sorted(original)[:threads]))
    try:
        import jax
        import jax.numpy as jnp

        jax.jit(lambda x: x + 1)(jnp.zeros(2)).block_until_ready()
    finally:
        os.sched_setaffinity(0, original)
        for tid in _thread_ids() - before:
            with contextlib.suppress(OSError):  # a thread that has ended meanwhile
                os.sched_setaffinity(tid, original)
    return True


@contextlib.contextmanager
def _quiet_jaxmarl_import() -> Iterator[None]:
    """Silence what JaxMARL prints on import, and undo its reset of ``sys.stdout`` / ``sys.stderr``.

    JaxMARL 0.2.0 prints about optional environments, and its MABrax module sets ``sys.stdout`` and ``sys.stderr``
    to ``sys.__stdout__`` / ``sys.__stderr__``, which would bypass any capture (pytest, notebooks) from then on.
    """
    saved = sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__
    sink = io.StringIO()
    sys.stdout = sys.__stdout__ = sink
    try:
        yield
    finally:
        sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__ = saved


def configure_jax() -> ModuleType:
    """Import JAX with sb3_mapd's thread settings (see the module docstring); they are applied on the first call only.

    :return: the ``jax`` module
    :raises MissingSMAXDependencyError: when JAX is not installed, naming the install command
    :raises ValueError: if :data:`THREADS_VARIABLE` is not a non-negative integer
    """
    global _settings
    if _settings is None:
        threads = requested_threads()
        xla_flags = _add_xla_flags() if "jax" not in sys.modules else os.environ.get("XLA_FLAGS", "")
        try:
            applied = _start_jax_with_thread_cap(threads)
        except ImportError:
            raise MissingSMAXDependencyError(f"SMAX environments need JAX and JaxMARL: {SMAX_INSTALL_HINT}") from None
        _settings = {"xla_flags": xla_flags, "threads": threads, "thread_cap_applied": applied}
    import jax

    return jax


def import_smax() -> tuple[ModuleType, ModuleType, ModuleType]:
    """Import JAX (through :func:`configure_jax`) and JaxMARL's SMAX.

    :return: ``(jax, jax.numpy, jaxmarl.environments.smax)``
    :raises MissingSMAXDependencyError: when JaxMARL (the ``smax`` extra) is not installed, naming the install command
    """
    jax = configure_jax()
    try:
        import jax.numpy as jnp

        with _quiet_jaxmarl_import():
            from jaxmarl.environments import smax
    except ImportError:
        raise MissingSMAXDependencyError(f"SMAX environments need JaxMARL: {SMAX_INSTALL_HINT}") from None
    return jax, jnp, smax
