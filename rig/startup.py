"""SIGINT/SIGTERM from the process's first instruction until the control loop takes over.

Three phases, each with its own handler:

* imports (``install_import_handlers``, the first statement of the entry points): nothing is
  open yet, so the handler writes one line and ends the process at once with 128 + signal
  (``os._exit``: an exception here would surface as a traceback from inside some import);
* start-up (``install_startup_handlers``, from ``main()``): the handler raises
  ``SignalInterrupt`` (a KeyboardInterrupt), so ``finally`` blocks run — a session file
  already opened is finished — and ``main`` prints one line and returns 128 + signal;
* the run: rig/commands/run.py's StopSignals replaces both while the loop runs (stop at the
  next tick, amplifier disabled, summary) and puts the start-up handler back after.

``deferred_signals`` holds a signal back while an object that must be cleaned up is being
created and bound to a name (the session writer), so the handler can never fire in between.
"""
from __future__ import annotations

import _thread
import os
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def describe(signum: int) -> str:
    return "interrupted (SIGINT)" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"


def install_import_handlers(prog: str) -> None:
    """Exit at once with one line: nothing is open while the modules import."""
    def handler(signum: int, frame: object) -> None:
        os.write(2, f"{prog}: {describe(signum)} during start-up; nothing was started\n".encode())
        os._exit(128 + signum)

    _install(handler)


def _install(handler) -> None:
    """``handler`` for SIGINT and SIGTERM, except where the process was started with the signal
    ignored (``nohup``, a shell's background job): that choice is the parent's, as Python's own."""
    for sig in SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, handler)


class SignalInterrupt(KeyboardInterrupt):
    """SIGINT or SIGTERM during start-up; ``signum`` says which (exit status 128 + signum)."""

    def __init__(self, signum: int) -> None:
        super().__init__(describe(signum))
        self.signum = signum


def _raise(signum: int, frame: object) -> None:
    raise SignalInterrupt(signum)


def install_startup_handlers() -> None:
    """From here on a signal unwinds the stack (finally blocks run); main() reports it."""
    _install(_raise)
    if not getattr(sys.unraisablehook, "redelivers_signals", False):
        sys.unraisablehook = _redelivering(sys.unraisablehook)


def _redelivering(previous):
    """An unraisablehook that re-delivers a signal whose exception was raised where Python cannot
    raise (a weakref callback or ``__del__``, e.g. inside matplotlib while a figure is saved):
    instead of "Exception ignored" and a lost Ctrl-C, the main thread gets the signal again once
    the callback has returned (``_thread.interrupt_main`` from a short-lived thread, which waits a
    moment so the handler does not run inside this hook; started without waiting for it, as
    ``threading.Thread.start`` would). Anything else goes to ``previous``."""
    def hook(unraisable) -> None:
        exc = unraisable.exc_value
        if not isinstance(exc, KeyboardInterrupt):
            previous(unraisable)
            return
        signum = exc.signum if isinstance(exc, SignalInterrupt) else signal.SIGINT

        def again() -> None:
            time.sleep(REDELIVER_DELAY_S)
            _thread.interrupt_main(signum)

        _thread.start_new_thread(again, ())

    hook.redelivers_signals = True
    return hook


# how long the re-delivery waits, so the hook and the C code that called it have returned
REDELIVER_DELAY_S = 0.02


def exit_status(exc: KeyboardInterrupt) -> int:
    return 128 + (exc.signum if isinstance(exc, SignalInterrupt) else signal.SIGINT)


@contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back for the body (the handler only notes them); the first one that
    arrived is handed to the previous handler on exit. Python runs signal handlers in the main
    thread whichever thread the signal hit, so this holds whatever threads exist."""
    pending: list[int] = []

    def note(signum: int, frame: object) -> None:
        pending.append(signum)

    try:
        previous = {sig: signal.signal(sig, note) for sig in SIGNALS}
    except ValueError:             # not the main thread: signals are not this thread's to handle
        yield
        return
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if pending:
            handler = previous[pending[0]]
            if callable(handler):
                handler(pending[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(pending[0])
