"""The session writer's own process: JSON encoding, MCAP chunks, zstd, the file.

It receives batches from SessionWriter's feeder thread over a pipe and does all the
per-message work, so none of it competes with the 1 kHz loop for the parent's interpreter
lock. It ignores SIGINT/SIGTERM (a Ctrl-C reaches the whole process group; the parent
decides when the session ends) and finishes the file when the parent says so, or when
the pipe reaches EOF because the parent died: even a SIGKILLed rig leaves a finished file.

Run as ``python -m rig.session.writer_proc FD`` by SessionWriter, FD one end of a socket
pair. Light imports only (no scipy/matplotlib): it starts in ~0.2 s.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from ..records import TICK_FIELDS
from . import live as L
from . import schema as S
from .mcapfile import open_writer

ORPHANED = "unknown: the rig process ended without closing the session (killed?)"


class SessionFile:
    """One session's MCAP file: metadata up front, then frames/events/ticks as they come."""

    def __init__(self, path: str, setup: dict[str, Any]) -> None:
        self.file = open(path, "wb")
        self.mcap, self.ch = open_writer(self.file, setup["chunk_size"])
        self.real = setup["clock"] == "real"
        self.start_ns, self.period_ns = setup["start_ns"], setup["period_ns"]
        self.name_of = setup["names"].get
        self.sync_id = setup["sync_id"]
        for name, data in setup["metadata"].items():
            self.mcap.add_metadata(name, data)
        for name, (media, data) in setup["attachments"].items():
            self.mcap.add_attachment(self.start_ns, self.start_ns, name, media, data)
        self.seq = dict.fromkeys(self.ch.values(), 0)
        self.sync_ns: dict[int, int] = {}
        self.frames = self.events = self.ticks = 0

    def frames_from(self, records: bytes) -> None:
        """Frames packed as schema.FRAME_RECORD, in the order the rig saw them."""
        add = self.mcap.add_message
        ch_tx, ch_rx = self.ch[S.TOPIC_TX], self.ch[S.TOPIC_RX]
        seq, name_of, sync_id, encode_frame = self.seq, self.name_of, self.sync_id, S.encode_frame
        real, start, period = self.real, self.start_ns, self.period_ns
        for wall, ts, cob, flags, dlc, n, k, data in S.FRAME_RECORD.iter_unpack(records):
            tx, ext = bool(flags & S.F_TX), bool(flags & S.F_EXT)
            log = round(wall * 1e9) if real else start + k * period
            if tx and cob == sync_id and not ext:
                self.sync_ns[k] = log        # a real-clock tick is logged at its SYNC
            ch = ch_tx if tx else ch_rx
            seq[ch] += 1
            add(ch, log, encode_frame(ts, cob, None if ext else name_of(cob), ext, bool(flags & S.F_RTR),
                                      bool(flags & S.F_ERR), bool(flags & S.F_FD), bool(flags & S.F_BRS),
                                      bool(flags & S.F_ESI), dlc, data[:n]), log, seq[ch])
            self.frames += 1

    def events_from(self, events: list[tuple]) -> None:
        add, ch = self.mcap.add_message, self.ch[S.TOPIC_EVENT]
        for wall, t, kind, data in events:
            log = round(wall * 1e9) if self.real else self.start_ns + round(t * 1e9)
            self.seq[ch] += 1
            add(ch, log, S.encode_event(t, kind, data), log, self.seq[ch])
            self.events += 1

    def tick_rows(self, first: int, raw: dict[str, bytes]) -> None:
        columns = {name: np.frombuffer(raw[name], dtype=dtype) for name, dtype in TICK_FIELDS.items()}
        ch = self.ch[S.TOPIC_TICK]
        add, sync_ns, real = self.mcap.add_message, self.sync_ns, self.real
        base, period = self.start_ns, self.period_ns
        n = len(columns["t"])
        for k, payload in enumerate(S.encode_ticks(columns, 0, n, first_k=first), start=first):
            log = sync_ns.pop(k, None) if real else None
            if log is None:
                log = base + k * period
            add(ch, log, payload, log, k + 1)
        self.ticks += n

    def finish(self, result: dict[str, str]) -> None:
        self.mcap.add_metadata(S.META_RESULT, result)
        self.mcap.finish()
        self.file.flush()
        os.fsync(self.file.fileno())
        self.file.close()


def child_main(conn: Connection, path: str, setup: dict[str, Any]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        out = SessionFile(path, setup) if path is not None else L.NoFile()   # None: live only
        live = L.start(setup)                                                  # None without --live
    except BaseException as exc:     # cannot create/write the file: tell the parent, which raises
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", {"pid": os.getpid(), "live_port": live.port if live else None}))
    cpu0 = time.process_time()               # the work, not the start-up imports
    flush_every = setup["flush_interval"]
    last_flush = time.monotonic()
    result: dict[str, str] = {"reason": ORPHANED}
    parent_stats: dict[str, str] = {}
    error = ""
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break                            # the parent died: finish what we have
            if msg[0] == "close":
                _, res, parent_stats = msg
                result = res or {"reason": "unknown (no result recorded)"}
                break
            _, frames, events, first, columns = msg
            if frames:
                out.frames_from(frames)
            if events:
                out.events_from(events)
            if columns is not None:
                out.tick_rows(first, columns)
            if live is not None:
                live.batch(frames, events, first, columns)
            now = time.monotonic()
            if now - last_flush >= flush_every:   # a crash of this process loses at most this much
                out.mcap.flush()
                last_flush = now
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
    stats = {"frames": str(out.frames), "ticks": str(out.ticks), "events": str(out.events),
             "writer_cpu_s": f"{time.process_time() - cpu0:.3f}", "writer_error": error, **parent_stats}
    try:
        out.finish({**result, **stats})
    except BaseException as exc:
        error = error or f"{type(exc).__name__}: {exc}"
    if live is not None:                     # after the file is safe: the live view may linger
        try:
            live.close()
        except BaseException as exc:
            error = error or f"live: {type(exc).__name__}: {exc}"
    try:
        conn.send(("done", {**stats, "writer_error": error}))
    except (OSError, ValueError):
        pass


WRITER_NICE = 19           # where SCHED_IDLE is not available


def lower_priority() -> str:
    """Run only when the CPU is otherwise idle: the writer has slack, the loop has deadlines.

    SCHED_IDLE (Linux) is preempted at once by any waking normal thread (the loop, the
    simulated device); plain nice 19 can still hold a core for a scheduler slice. Being a
    process of its own, the writer has no interpreter lock to invert priorities with.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return "SCHED_IDLE"
    except (AttributeError, OSError):
        pass
    try:
        os.nice(WRITER_NICE)
        return f"nice {WRITER_NICE}"
    except OSError:
        return "normal"


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    conn = Connection(int(argv[1]))
    try:
        path, setup = conn.recv()
    except (EOFError, OSError):
        return 1
    if setup.get("idle_priority"):
        lower_priority()
    child_main(conn, path, setup)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
