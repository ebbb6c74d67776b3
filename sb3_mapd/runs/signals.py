"""SIGINT and SIGTERM during ``train``: finish the current env step, save, and exit as the shell expects.

Ctrl-C sends SIGINT; ``timeout``, Slurm, Kubernetes and systemd send SIGTERM. Both end training the same way:
:class:`StopOnSignal` (a callback) ends ``learn`` at the next env step, so that the model and the callbacks' state
are saved between two steps, never in the middle of an update or a MADPS round. A second signal interrupts at once
(:class:`Interrupted`). While files are being written the signals are only noted, so that a save is never cut short.
The exit code is ``128 + signal``: 130 after SIGINT, 143 after SIGTERM.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

from stable_baselines3.common.callbacks import BaseCallback

#: The signals that end a training run with a save.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A second signal (or one outside ``learn``): stop at once.

    :param signum: the signal received
    """

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class StopOnSignal(BaseCallback):
    """Ends ``learn`` at the next env step after SIGINT or SIGTERM (install it with :meth:`installed`).

    :attr:`received` is the first signal received (``None`` before); :attr:`graceful` whether a first signal only asks
    ``learn`` to stop (during training) or raises :class:`Interrupted` (outside it); within :meth:`deferred` signals are
    only noted.
    """

    def __init__(self) -> None:
        super().__init__()
        self.received: int | None = None
        self.graceful = True
        self._deferring = 0

    @property
    def exit_code(self) -> int:
        """:return: ``128 + signal`` of the signal received (130 for SIGINT, 143 for SIGTERM)"""
        if self.received is None:
            raise RuntimeError("no signal received")
        return 128 + int(self.received)

    @property
    def name(self) -> str:
        """:return: the name of the signal received (``SIGINT``, ``SIGTERM``)"""
        return "" if self.received is None else signal.Signals(self.received).name

    def _on_step(self) -> bool:
        return self.received is None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        first = self.received is None
        if first:
            self.received = signum
        if self._deferring:
            return
        if not first or not self.graceful:
            raise Interrupted(signum)

    @contextlib.contextmanager
    def installed(self) -> Iterator[StopOnSignal]:
        """Handle SIGINT and SIGTERM within the block; the previous handlers are restored after it.

        Only the main thread can handle signals: in another thread (a run started from a thread pool) the block
        changes nothing and the signals keep their handlers.
        """
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
        for signum in STOP_SIGNALS:
            signal.signal(signum, self._handle)
        try:
            yield self
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """Within the block a signal is noted (:attr:`received`) but interrupts nothing: files are being written."""
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1
