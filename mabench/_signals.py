"""Signals: a termination (``kill``, a closed terminal, a scheduler's stop) ends a command the way
Ctrl-C does, keeping what finished; worker processes leave both to the main process."""

from __future__ import annotations

import contextlib
import signal

#: signals the command line turns into an interruption (those this platform has)
TERMINATIONS = tuple(getattr(signal, n) for n in ("SIGTERM", "SIGHUP") if hasattr(signal, n))


_received = 0  #: interruptions received while :func:`interrupt_on_termination` is in force
_termination: int | None = None  #: the last termination signal received (not Ctrl-C), for the exit status


def received() -> int:
    """How many interruptions (Ctrl-C or a termination) the command has received so far. Compiled
    code can swallow the KeyboardInterrupt a handler raises (CasADi stops IPOPT and returns a failed
    solve): a caller that sees this count change across such a call re-raises it."""
    return _received


def termination() -> int | None:
    """The number of the last termination signal (SIGTERM, SIGHUP) the command received, None if
    none (Ctrl-C is not one): a command it stopped exits with 128 + that number, as a POSIX tool."""
    return _termination


def _interrupt(signum, frame):
    global _received, _termination
    _received += 1
    if signum != signal.SIGINT:
        _termination = signum
    raise KeyboardInterrupt(f"stopped by {signal.Signals(signum).name}")


@contextlib.contextmanager
def interrupt_on_termination():
    """While inside (the main process of a command): SIGTERM and SIGHUP raise KeyboardInterrupt,
    so the command stops as on Ctrl-C (finished episodes written, training state saved), and
    Ctrl-C raises it as Python's own handler does; both are counted (:func:`received`). The
    previous handlers are restored on the way out."""
    global _termination
    _termination = None  # this command's own (a process can run several: the tests, the Python API)
    # a signal the process was started to ignore (nohup's SIGHUP, a background job's SIGINT) stays ignored
    previous = {
        sig: signal.signal(sig, _interrupt)
        for sig in (*TERMINATIONS, signal.SIGINT)
        if signal.getsignal(sig) not in (signal.SIG_IGN, None)
    }
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def deferred():
    """While inside: Ctrl-C and the terminations are held (blocked in this thread) and delivered on
    the way out, so that a second Ctrl-C cannot cut a save that keeps what the first one stopped.
    Where signals cannot be blocked (not the main thread, no ``pthread_sigmask``) it does nothing."""
    signals = {signal.SIGINT, *TERMINATIONS}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, signals)
    except (AttributeError, ValueError, OSError):
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def worker_signals() -> None:
    """In a worker process: Ctrl-C is the main process's (a terminal sends it to the whole process
    group; the main process keeps what finished and stops the workers), and a termination ends
    the worker at once, as it would without :func:`interrupt_on_termination` inherited."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for sig in TERMINATIONS:
        signal.signal(sig, signal.SIG_DFL)
