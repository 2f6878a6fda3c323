"""``rig replay SESSION.mcap``: a logged session back onto a bus, re-run, or re-sensed offline.

--to IFACE     the frames with their logged spacing (--speed F: F times faster, 0: no waiting)
--sensing S    what scheme S would have estimated from the logged encoder stream (Table 2-style)
--rerun        a lockstep session's config again; compared bit for bit with the logged states
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from rig.drivers.bus import open_bus
from rig.output import check_file

from rig.sensing import registry as sensing_registry
from rig.session.reader import Frames, SessionError, load_session, read_frames


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", type=Path, metavar="SESSION.mcap")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--to", metavar="IFACE", help="bus to send the frames to (as rig run --iface)")
    schemes = sensing_registry.names()
    mode.add_argument("--sensing", action="append", choices=schemes + ("all",), metavar="SCHEME",
                      help=f"re-run a sensing scheme offline on the logged encoder stream "
                           f"({', '.join(schemes)} or all; repeatable)")
    mode.add_argument("--rerun", action="store_true",
                      help="re-run a lockstep session's config and compare every logged state")
    p.add_argument("--speed", type=float, default=1.0, metavar="F",
                   help="with --to: F times the logged pace (0: as fast as possible)")
    p.add_argument("--timeline", choices=("bus", "session"), default="bus",
                   help="with --to: space frames by their bus timestamps, or by the session timeline "
                        "(for a lockstep session: simulated time, its true 1 kHz pace)")
    p.add_argument("--frames", choices=("all", "tx", "rx"), default="all",
                   help="with --to: all frames, only those the rig sent, or only those it received")
    p.add_argument("--out", type=Path, default=None, metavar="PATH", help="with --rerun: keep the re-run's session file")
    p.add_argument("--force", action="store_true",
                   help="with --out: replace an existing file (never SESSION.mcap itself)")


def main(args: argparse.Namespace) -> int:
    from rig.cli import UserError
    if args.speed < 0:
        raise UserError("--speed: must be 0 (no waiting) or positive")
    if not args.session.is_file():
        raise UserError(f"{args.session}: no such session file")
    if args.out is not None:
        if not args.rerun:
            raise UserError("--out: only with --rerun (the re-run's session file)")
        check_file(args.out, "--out", args.force, inputs=(args.session,))   # before the run, not after
    try:
        if args.to is not None:
            return _to_bus(args)
        if args.rerun:
            return _rerun(args)
        return _sensing(args)
    except SessionError as exc:
        raise UserError(str(exc)) from None


def _note(path: Path, state: str | None) -> None:
    """A torn or damaged file: one line saying so and where (the work goes on up to there)."""
    if state:
        print(f"{path}: {state}", file=sys.stderr)


def _to_bus(args: argparse.Namespace) -> int:
    from rig.session.replay import play
    sc, frames = read_frames(args.session)        # before the bus: a file that is no session opens nothing
    _note(args.session, sc.state() if (sc.tear or sc.damage) else None)
    bus = open_bus(args.to)
    t0 = time.perf_counter()
    try:
        tty = sys.stderr.isatty()

        def progress(n: int, t: float) -> None:
            if tty:
                sys.stderr.write(f"\rreplay: {n} frames, {t:.2f} s of the log")
                sys.stderr.flush()
        try:
            n = play(frames.to_list() if isinstance(frames, Frames) else frames, bus, args.speed, args.timeline,
                     args.frames, progress)
        except KeyboardInterrupt:
            print("\nreplay: interrupted", file=sys.stderr)
            return 130
    finally:
        bus.shutdown()
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    print(f"replayed {n} frames ({args.frames}) of {args.session} to {args.to} in "
          f"{time.perf_counter() - t0:.2f} s (speed {args.speed:g}, {args.timeline} timeline)")
    if sc.tear or sc.damage:
        print(f"note: the file is {sc.state()}; replayed up to there")
    return 0


def _rerun(args: argparse.Namespace) -> int:
    from rig.session.replay import rerun
    session = load_session(args.session, frames=True)
    _note(args.session, session.tear)
    _, cmp = rerun(session, args.out, args.force)
    frames = ", ".join(f"{n} {d}" for d, n in cmp.frames.items())
    if not session.complete:
        verdict = "identical" if cmp.identical else "DIFFERENT"
        print(f"rerun of {args.session}: {session.state}; what it holds ({cmp.ticks} ticks, frames {frames}) is "
              f"{verdict} to the re-run's start" + ("" if cmp.identical else ":"))
        for d in cmp.differences:
            print(f"  {d}")
        return 1
    if cmp.identical:
        print(f"rerun of {args.session}: identical — {cmp.ticks} ticks × {len(cmp.columns)} state columns "
              f"({', '.join(cmp.columns)}) and frames ({frames}) equal bit for bit")
        return 0
    print(f"rerun of {args.session}: DIFFERENT")
    for d in cmp.differences:
        print(f"  {d}")
    return 1


def _sensing(args: argparse.Namespace) -> int:
    from rig.session.replay import offline_sensing
    schemes = sensing_registry.names() if "all" in args.sensing else tuple(dict.fromkeys(args.sensing))
    session = load_session(args.session)
    _note(args.session, session.tear)
    if session.n == 0:
        raise SessionError(f"{args.session}: no tick rows to re-run the sensing on ({session.state})")
    try:
        res = offline_sensing(session, schemes)
    except (KeyError, TypeError, ValueError) as exc:
        raise SessionError(f"{args.session}: its config cannot drive the sensing schemes "
                           f"({type(exc).__name__}: {str(exc)[:80]})") from None
    t = session.ticks["t"]
    w = res.window
    if w.stop <= w.start:
        raise SessionError(f"{args.session}: no steady state to compare (session shorter than settle_time "
                           f"+ one reference cycle)")
    print(f"offline sensing on {args.session}: logged scheme {session.scheme}, {session.n} encoder samples "
          f"({res.missing} missing), steady state t = {t[w.start]:.3f}–{t[w.stop - 1] + session.period:.3f} s "
          f"({res.cycles} cycles); sensed angle vs the angle at t_k + {res.offset * 1e3:g} ms")

    def f(x: float | None, spec: str) -> str:
        return "—" if x is None else format(x, spec)
    print(f"{'scheme':<12} {'vs true θ: p-p %':>17} {'RMS rad':>10}   {'vs θ_d: p-p %':>14} {'RMS rad':>10}")
    for r in res.rows:
        note = ""
        if r.reproduces_logged is not None:
            note = "  (the session's scheme: reproduces the logged sensed angle exactly)" if r.reproduces_logged \
                else "  (the session's scheme: DIFFERS from the logged sensed angle)"
        print(f"{r.scheme:<12} {f(r.vs_true_pp, '.4f'):>17} {f(r.vs_true_rms, '.3e'):>10}   "
              f"{f(r.vs_ref_pp, '.4f'):>14} {f(r.vs_ref_rms, '.3e'):>10}{note}")
    if all(r.vs_true_pp is None for r in res.rows):
        print("(no true angle in this session: it ran on real hardware; vs θ_d includes the tracking error)")
    return 0
