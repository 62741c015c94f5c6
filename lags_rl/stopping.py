"""How a run stops on a signal: Ctrl-C (SIGINT) and SIGTERM, to the trainer or to its whole group.

A terminal's Ctrl-C sends SIGINT to every process of the foreground group, and GNU ``timeout``,
Slurm and container stops send SIGTERM to every process of the job: the trainer's collector
workers get the signal too. The trainer is the one that must react (finish its step, save, stop
its workers); a worker that dies of the signal on its own makes the stop look like a crash. So
child processes are started with SIGINT and SIGTERM blocked (:meth:`StopSignals.shielding_children`:
a blocked signal stays blocked across ``fork`` and ``exec``) and the trainer ends them itself.
Ray blocks SIGINT in the services it starts for the same reason.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Any, Iterator

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_code(signum: int) -> int:
    """128 + the signal, as shells report a process the signal ended: 130 for SIGINT, 143 for SIGTERM."""
    return 128 + int(signum)


def stop_status(signum: int) -> str:
    """The status of a run a signal stopped: ``"stopped by SIGINT"``."""
    return f"stopped by {signal.Signals(signum).name}"


class RunInterrupted(BaseException):
    """A second SIGTERM: stop at once (a second SIGINT raises ``KeyboardInterrupt``)."""


class StopRequested(BaseException):
    """The first stop signal arrived while the run waited on its workers (:meth:`StopSignals.waiting`):
    the wait is abandoned, nothing of the learner's state is half-done."""

    def __init__(self, signum: int) -> None:
        super().__init__(stop_status(signum))
        self.signum = signum


class StopSignals:
    """Ctrl-C (SIGINT) and SIGTERM during a run, as a context manager around it.

    The first signal asks the run to stop (:attr:`received`): while the trainer computes, it stops
    after the current step (an exception raised at an arbitrary point can be lost, e.g. inside
    torchrl's loss, where a context manager's exit turns a KeyboardInterrupt into a RuntimeError);
    while it waits on its workers (:meth:`waiting`), the wait ends at once with
    :class:`StopRequested`. A second signal stops at once (KeyboardInterrupt, or
    :class:`RunInterrupted` for SIGTERM). :meth:`hold` ignores both while the final checkpoint is
    written. SIGINT is left alone where it is ignored (a background job of a non-interactive
    shell). Outside the main thread nothing is installed.

    A small thread that does nothing but wait keeps both signals unblocked while
    :meth:`shielding_children` blocks them in the main thread: the kernel hands a signal to a
    thread that does not block it, and Python runs the handler in the main thread.
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self._previous: dict[int, Any] = {}
        self._waiting = 0
        self._done = threading.Event()
        self._receiver: threading.Thread | None = None
        self._depth = 0  # entered by main() and again by train(): installed once, restored at the last exit

    def __enter__(self) -> "StopSignals":
        self._depth += 1
        if self._depth == 1 and threading.current_thread() is threading.main_thread():
            if _early and self.received is None:  # arrived while the command was importing
                self.received = _early.pop()
            for signum in STOP_SIGNALS:
                if signal.getsignal(signum) is signal.SIG_IGN and signum == signal.SIGINT:
                    continue
                self._previous[signum] = signal.signal(signum, self._handle)
            self._receiver = threading.Thread(target=self._done.wait, name="stop-signal receiver", daemon=True)
            self._receiver.start()  # before any shielding: it inherits this thread's (unblocked) signal mask
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is not None:
            raise KeyboardInterrupt() if signum == signal.SIGINT else RunInterrupted()
        self.received = signum
        when = "now" if self._waiting else "after this update"
        print(f"\n{signal.Signals(signum).name}: stopping {when} and saving (again: stop at once)", file=sys.stderr,
              flush=True)
        if self._waiting:
            raise StopRequested(signum)

    @property
    def status(self) -> str | None:
        """``"stopped by SIGINT"`` / ``"stopped by SIGTERM"`` once a signal arrived, else None."""
        return stop_status(self.received) if self.received is not None else None

    def check(self) -> None:
        """:class:`StopRequested` if a stop signal arrived (for loops that wait in short steps)."""
        if self.received is not None:
            raise StopRequested(self.received)

    @contextmanager
    def waiting(self) -> Iterator[None]:
        """While inside, the first signal ends the wait at once (:class:`StopRequested`): for waits
        on workers that can be abandoned (their result is not needed once the run stops)."""
        self.check()
        self._waiting += 1
        try:
            yield
        finally:
            self._waiting -= 1

    @contextmanager
    def shielding_children(self) -> Iterator[None]:
        """Block SIGINT and SIGTERM in this thread while it starts child processes (collector
        workers, a local Ray): they inherit the block, so a signal to the whole process group
        reaches only the trainer, which stops them. A signal that arrives meanwhile is handled
        by the receiver thread, or when the block ends."""
        if self._receiver is None:
            yield
            return
        with stop_signals_blocked():
            yield

    def hold(self) -> None:
        for signum in self._previous:
            signal.signal(signum, signal.SIG_IGN)

    def __exit__(self, *exc) -> None:
        self._depth -= 1
        if self._depth > 0:
            return
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()
        self._done.set()


@contextmanager
def stop_signals_blocked() -> Iterator[None]:
    """SIGINT and SIGTERM blocked in this thread while inside: the child processes it starts (and
    the threads, which start replacements) inherit the block, so a signal to the whole process
    group waits in them until they set their own handlers (or is the parent's alone to handle).
    The ``multiprocessing`` resource tracker is started first: its start unblocks both signals
    in the thread that starts it, which would undo the block for every child after it."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    before = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


# ------------------------------------------------------------------------------- before the run exists
STOPPING_COMMANDS = ("lags_rl.train",)  # the commands whose main() enters StopSignals
_early: list[int] = []  # a stop signal that arrived while such a command was still importing


def _main_module() -> str | None:
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    return getattr(spec, "name", None)


def _early_handler(signum, frame) -> None:
    if _main_module() in STOPPING_COMMANDS:  # its StopSignals takes the signal over (StopSignals.__enter__)
        if not _early:
            _early.append(signum)
        return
    # any other command: what the signal does by default
    signal.signal(signum, signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt()
    os.kill(os.getpid(), signum)


def record_early_signals() -> None:
    """Record SIGINT / SIGTERM while ``python -m lags_rl.<command>`` still imports torch (a few
    seconds on a loaded machine): for ``lags_rl.train`` the run then stops cleanly as soon as its
    :class:`StopSignals` is entered; for any other command the signal does what it does by default.
    Called on the import of the package under ``python -m`` only (``sys.argv[0] == "-m"`` while
    Python locates the module); handlers are left alone where SIGINT is ignored."""
    if sys.argv[:1] != ["-m"] or threading.current_thread() is not threading.main_thread():
        return
    for signum in STOP_SIGNALS:
        if signal.getsignal(signum) in (signal.SIG_DFL, signal.default_int_handler):
            signal.signal(signum, _early_handler)
