"""``rig run``: one control session, live status line, summary at the end."""
from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from typing import TYPE_CHECKING

from rig.config.load import RigConfig
from rig.startup import deferred_signals
from rig.commands.common import (add_live_arguments, add_run_arguments, cli_overrides, cli_settings, config_source,
                     live_options, plant_line, resolve_config)

if TYPE_CHECKING:     # imported where used: a bad config is rejected without loading the loop
    from rig.control.loop import ControlLoop, RunResult
    from rig.session.live import LiveOptions
    from rig.session.writer import SessionWriter

STATUS_PERIOD_S = 0.25


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_run_arguments(p)
    p.add_argument("--out", type=Path, default=None, metavar="PATH",
                   help="session file (MCAP); default sessions/<UTC time>_<scheme>.mcap")
    p.add_argument("--force", action="store_true",
                   help="with --out: replace an existing session file (never the input of the command)")
    p.add_argument("--no-log", action="store_true", help="do not log the session")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    add_live_arguments(p)


class StatusLine:
    """Prints the loop's progress from its own thread, so the 1 kHz path does no terminal I/O."""

    def __init__(self, loop: "ControlLoop", cfg: RigConfig, stream=None, label: str = "") -> None:
        # sys.stderr when the run starts, not when this module was imported (it may have been replaced)
        stream = sys.stderr if stream is None else stream
        self.loop, self.cfg, self.stream, self.label = loop, cfg, stream, label
        self.tty = stream.isatty()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="status", daemon=True)

    def line(self) -> str:
        lp, c = self.loop, self.loop.counters
        k = lp.k
        recs = lp.records.columns
        late = recs["lateness"][max(0, k - 250):k]
        late_max = float(late.max() * 1e6) if len(late) and late.max() == late.max() else 0.0
        pp = self.cfg.control.trajectory.peak_to_peak
        err_pct = lp.last_error / pp * 100.0
        return (f"{self.label}{lp.scheme:>10} {k * lp.period:7.2f}/{lp.n_ticks * lp.period:.2f} s  "
                f"e {lp.last_error * 1e3:+7.3f} mrad ({err_pct:+6.2f} % of 2A = {pp:g} rad)  late max {late_max:6.0f} µs  "
                f"missed {c.missed_deadlines}  lost {c.missed_samples}")

    def _run(self) -> None:
        every = 1 if self.tty else round(2.0 / STATUS_PERIOD_S)
        n = 0
        while not self._stop.wait(STATUS_PERIOD_S):
            n += 1
            if n % every == 0:
                self.stream.write(("\r" + self.line()) if self.tty else self.line() + "\n")
                self.stream.flush()

    def __enter__(self) -> "StatusLine":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        if self.tty:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()


class StopSignals:
    """SIGINT/SIGTERM ask the loop to stop at the next tick; it then disables the amplifier,
    sends NMT stop and returns normally, so the session is closed and the summary printed.

    The handler only sets a flag (no exception can tear the stop sequence apart). A second
    signal raises KeyboardInterrupt at once, for a loop that is stuck; the amplifier's master
    watchdog is the backstop then. Exit status 128 + signal number (130 SIGINT, 143 SIGTERM).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, loop: "ControlLoop") -> None:
        self.loop = loop
        self.received: list[int] = []
        self._previous: dict[int, object] = {}

    def _handler(self, signum: int, frame: object) -> None:
        self.received.append(signum)
        if len(self.received) > 1:
            raise KeyboardInterrupt
        reason = "interrupted (Ctrl-C)" if signum == signal.SIGINT else f"stopped by {signal.Signals(signum).name}"
        self.loop.request_stop(reason, 128 + signum)

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)


def rig_bus(cfg: RigConfig, iface: str | None):
    """rig.runner.rig_bus, imported when a run starts (python-can is not needed to reject a config)."""
    from rig.runner import rig_bus as open_rig_bus
    return open_rig_bus(cfg, iface)


def execute(cfg: RigConfig, iface: str | None, quiet: bool = False, sink=None, label: str = "",
            tuning=None, law=None) -> "RunResult":
    """One run; a sink with attach()/set_result() (the session writer) gets the records and the result.
    Online tuning: ``tuning`` (e.g. a replay's logged changes), else the session writer's inbox.
    ``law``: the loop's law instead of the configured ControlLaw (`rig identify`'s excitation)."""
    from rig.control.loop import ControlLoop
    from rig.control.realtime import RealtimeSetup, loop_cpu
    from rig.runner import is_external
    lc = cfg.control.loop
    wait_for_client = getattr(sink, "wait_for_client", None)
    if wait_for_client is not None:           # --live-wait, where Ctrl-C interrupts it (run set-up's handlers)
        wait_for_live_client(sink)
    with rig_bus(cfg, iface) as bus:
        loop = ControlLoop(cfg, bus, sink, tuning if tuning is not None else getattr(sink, "tuning", None), law=law,
                           external_bus=is_external(iface))
        if hasattr(sink, "attach"):
            sink.attach(loop.records)
        # the session writer chose the loop's CPU when it kept its own process off it
        cpu = sink.loop_cpu if hasattr(sink, "loop_cpu") else loop_cpu(lc)
        with StopSignals(loop), RealtimeSetup(lc.realtime_priority, cpu, lockstep=lc.clock == "sim",
                                                slice_us=lc.slice_us) as rt:
            print(f"rig run: sensing {loop.scheme}, clock {lc.clock}, {lc.duration:g} s on "
                  f"{iface or 'the embedded simulated device'} (hardware {cfg.hardware}); Ctrl-C stops safely",
                  file=sys.stderr, flush=True)
            if quiet:
                result = loop.run()
            else:
                with StatusLine(loop, cfg, label=label):
                    result = loop.run()
        result.realtime = str(rt.report)
    if hasattr(sink, "set_result"):
        sink.set_result(result)
    return result


def wait_for_live_client(writer: "SessionWriter", stream=sys.stderr) -> bool:
    """--live-wait: say that the run waits for a client, then whether one came or the wait ran out
    (a silent wait looks like a hang)."""
    wait = writer.live_wait
    if wait > 0:
        print(f"live: waiting up to {wait:g} s for a client to subscribe to /live/state (Ctrl-C stops)",
              file=stream, flush=True)
    came = writer.wait_for_client()
    if wait > 0:
        print("live: a client subscribed; starting the run" if came else
              f"live: no client subscribed to /live/state within {wait:g} s; starting the run without one",
              file=stream, flush=True)
    return came


def open_session(cfg: RigConfig, path: Path | None, iface: str | None, overrides: dict,
                 force: bool = False, live: "LiveOptions | None" = None, log: bool = True,
                 settings: dict | None = None) -> "SessionWriter":
    """The session writer, logging to ``path`` (default sessions/…) and/or serving ``live``; ``log``
    False: live only (the writer process still runs, but writes no file). Call it inside
    ``deferred_signals()`` and bind the result in the same statement, so that a signal cannot leave
    an open writer nobody closes. ``force``: an existing file may be replaced (rig run --out
    --force; rig.output's rule). ``settings``: the
    --set overrides (recorded as the session's ``set``)."""
    from rig.cli import UserError
    from rig.session.live import LiveError
    from rig.session.writer import SessionWriter, default_session_path
    if log:
        path = path if path is not None else default_session_path(cfg.control.sensing.scheme)
    else:
        path = None
    try:
        writer = SessionWriter(path, cfg, iface=iface, overrides=overrides, live=live, settings=settings,
                               force=force)
    except LiveError as exc:
        raise UserError(str(exc), code=2) from None
    except OSError as exc:
        raise UserError(f"{path}: cannot write session file ({exc.strerror or exc})", code=1) from None
    if live is not None:
        tune = ", parameters tunable" if live.tune else ""
        print(f"live: Foxglove WebSocket on ws://{live.host}:{writer.live_port}{tune} (no authentication; "
              f"in Foxglove: Open connection → Foxglove WebSocket)", file=sys.stderr, flush=True)
    return writer


def close_session(writer: "SessionWriter") -> str:
    """Finish the file even if Ctrl-C comes again meanwhile; one line for the summary."""
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main_thread else None
    try:
        writer.close(keep_empty=False)      # a run that never reached its bus leaves no file
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if writer.path is None:
        line = f"session: not logged (live only; writer {writer.cpu_s:.2f} s CPU, dropped {writer.dropped})"
    elif not writer.kept and writer.error is None:
        line = f"session: none written ({writer.path}: the run logged nothing, it never reached its bus)"
    else:
        size = writer.path.stat().st_size if writer.path.exists() else 0
        line = (f"session: {writer.path} — {size / 1e6:.2f} MB, {writer.ticks_written} ticks, "
                f"{writer.frames_written} frames, {writer.events_written} events (writer {writer.cpu_s:.2f} s CPU, "
                f"max backlog {writer.max_backlog}, dropped {writer.dropped})")
    if writer.error is not None:
        line += f"\nsession log FAILED: {writer.error!r}"
    return line



def defaults_line(cfg: RigConfig) -> str:
    """The values the run took from the dataclass defaults, because no file set them."""
    return "config defaults used (not set in the files): " + ", ".join(cfg.defaults)


def main(args: argparse.Namespace) -> int:
    cfg = resolve_config(args)
    from rig.analysis.summary import format_summary
    live = live_options(args)
    writer = None
    try:
        if not args.no_log or live is not None:
            with deferred_signals():
                writer = open_session(cfg, args.out, args.iface, cli_overrides(args), args.force, live=live,
                                      log=not args.no_log, settings=cli_settings(args))
        result = execute(cfg, args.iface, args.quiet, writer)
    finally:
        session_line = close_session(writer) if writer is not None else None
    print(format_summary(result, cfg))
    print(f"config: {config_source(cfg)}")
    if cfg.plant_source is not None:
        print(plant_line(cfg))
    if cfg.defaults:
        print(defaults_line(cfg))
    if session_line:
        print(session_line)
    return result.exit_code
