"""Write a recorded session again through the session writer of the rig that is imported.

The size of a real-clock session depends on the machine's load (its jitter and stalls are in
the data), and on a shared machine a 60 s real-clock run is often stopped by a stall (the
device's SYNC timeout). To compare two writers on the *same* data, this feeds one session's
frames, tick rows and events to ``rig.session.writer_proc.SessionFile`` as the writer process
would have taken them: a poll every ``--poll`` s of the session's log time, the tick rows
shm.TICK_LAG ticks behind, a flush (every open chunk closed) every ``--flush`` s of log time
(default: the imported rig's FLUSH_REAL_S; lockstep: none, a lockstep minute is written
in about a second). Run it with another checkout's
interpreter to measure that checkout's writer (``/path/to/other/.venv/bin/python tools/...``).

Frames are re-created from the file: the rig's wall time from the log time (the float that
rounds back to it), the tick
index of each SYNC from the SYNCs' order; events get their session time as wall time (events
are a few kB). Prints the input and output sizes and the writer's CPU seconds.

    python benchmarks/session_rewrite.py S.mcap OUT.mcap
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from rig.session import schema as S
from rig.session import shm, writer
from rig.session.mcapfile import CHUNK_SIZE, scan
from rig.session.reader import load_session, read_frames
from rig.session.writer_proc import SessionFile


def ring_rows(fr, sync_id: int, real: bool, start_ns: int, period_ns: int) -> np.ndarray:
    """The frames as the loop stored them (schema.RING_DTYPE)."""
    c = fr.columns
    ring = np.zeros(len(fr), S.RING_DTYPE)
    log = c["log"].astype(np.int64)
    wall = log.astype(np.float64) * 1e-9
    for _ in range(8):                        # the float whose ns the writer rounds back to the log time
        off = np.round(wall * 1e9).astype(np.int64) - log
        if not off.any():
            break
        wall = np.where(off > 0, np.nextafter(wall, -np.inf), np.where(off < 0, np.nextafter(wall, np.inf), wall))
    ring["wall"] = wall
    ring["ts"] = c["timestamp"]
    ring["id"] = c["id"]
    flags = (c["is_extended"].astype(np.uint8) * S.F_EXT | c["is_rtr"].astype(np.uint8) * S.F_RTR
             | c["is_error"].astype(np.uint8) * S.F_ERR | c["is_fd"].astype(np.uint8) * S.F_FD
             | c["bitrate_switch"].astype(np.uint8) * S.F_BRS | c["error_state_indicator"].astype(np.uint8) * S.F_ESI
             | c["tx"].astype(np.uint8) * S.F_TX)
    ring["flags"] = flags
    ring["dlc"] = c["dlc"]
    ring["n"] = c["len"]
    if real:                                  # a real-clock tick's SYNC: its order
        sync = (c["id"] == sync_id) & c["tx"].astype(bool) & ~c["is_extended"].astype(bool)
        ring["k"] = np.maximum(np.cumsum(sync) - 1, 0)
    else:                                     # lockstep: the log time is start + k*T
        ring["k"] = (log - start_ns) // period_ns
    w = fr.data.shape[1]
    ring["data"][:, :w] = fr.data
    return ring


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("session")
    ap.add_argument("out")
    ap.add_argument("--poll", type=float, default=0.05, help="writer poll, s of log time")
    ap.add_argument("--flush", type=float, default=None, help="flush interval, s of log time")
    args = ap.parse_args(argv)
    sc = scan(args.session)
    meta = sc.metadata[S.META_SESSION]
    s = load_session(args.session)
    _, fr = read_frames(args.session)
    real = meta["clock"] == "real"
    # lockstep: a minute is written in about a second of wall time, less than FLUSH_SIM_S: no timed flush
    flush = args.flush if args.flush is not None else (writer.FLUSH_REAL_S if real else float("inf"))
    names = {int(k): v for k, v in json.loads(meta["frame_names"]).items()}
    sync_id = next(k for k, v in names.items() if v == "sync")
    period_ns = round(float(meta["period"]) * 1e9)
    start_ns = int(meta["start_ns"])
    setup = {"chunk_size": CHUNK_SIZE, "clock": meta["clock"], "start_ns": start_ns, "period_ns": period_ns,
             "sync_id": sync_id, "metadata": {k: v for k, v in sc.metadata.items() if k != S.META_RESULT},
             "attachments": {n: (a.media_type, a.data) for n, a in sc.attachments.items()}}
    ring = ring_rows(fr, sync_id, real, start_ns, period_ns)
    flog = fr.columns["log"].astype(np.int64)
    tlog = start_ns + np.arange(s.n, dtype=np.int64) * period_ns
    sync_log = flog[(ring["id"] == sync_id) & ((ring["flags"] & (S.F_TX | S.F_EXT)) == S.F_TX)]
    tlog[:min(len(sync_log), s.n)] = sync_log[:s.n]           # a real-clock row is taken after its SYNC
    events = [(start_ns * 1e-9 + e["t"], e["t"], e["kind"], e["data"]) for e in s.events]
    elog = np.array([round(e[0] * 1e9) for e in events], dtype=np.int64)
    # what the writer process's feed hands over: the timing columns on the file's grid (an older
    # file may hold them unrounded)
    cols = {name: np.ascontiguousarray(S.quantise_timing(s.ticks[name]) if name in S.TIMING_FIELDS else s.ticks[name])
            for name in S.TICK_KEYS[1:]}

    out = SessionFile(args.out, setup)
    cpu0 = time.process_time()
    poll_ns = round(args.poll * 1e9)
    flush_ns = round(flush * 1e9) if flush != float("inf") else 1 << 62
    t0 = int(min(flog[0] if len(flog) else start_ns, start_ns))
    t_end = int(max(flog[-1] if len(flog) else 0, tlog[-1] if len(tlog) else 0)) + poll_ns
    fi = ti = ei = 0
    last_flush = t0
    for now in range(t0 + poll_ns, t_end + 2 * poll_ns, poll_ns):
        fj = int(np.searchsorted(flog, now, "right"))
        ej = int(np.searchsorted(elog, now, "right")) if len(elog) else 0
        tj = max(ti, min(int(np.searchsorted(tlog, now, "right")) - shm.TICK_LAG, s.n))
        for a in range(fi, fj, 4096):
            out.frames_from(ring[a:min(fj, a + 4096)].tobytes())
        if ej > ei:
            out.events_from(events[ei:ej])
        if tj > ti:
            out.tick_rows(ti, {k: v[ti:tj].tobytes() for k, v in cols.items()})
        fi, ei, ti = fj, ej, tj
        if now - last_flush >= flush_ns:
            out.flush()
            last_flush = now
    if ti < s.n:
        out.tick_rows(ti, {k: v[ti:].tobytes() for k, v in cols.items()})
    cpu = time.process_time() - cpu0
    out.finish(dict(s.result or {}))
    import os
    size_in, size_out = os.path.getsize(args.session), os.path.getsize(args.out)
    print(f"{args.session}: {size_in / 1e6:.3f} MB, {s.n} ticks, {len(fr)} frames ({meta['clock']} clock) -> "
          f"{args.out}: {size_out / 1e6:.3f} MB (flush every {flush:g} s; writer CPU {cpu:.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
