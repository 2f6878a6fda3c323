"""The session writer's own process: CDR encoding (vectorised), MCAP chunks, zstd, the file.

Every ``poll`` s it takes what the rig's loop stored in the shared memory (rig/session/shm.py:
frames, events, tick rows) and does all the copying and per-message work, so none of it
competes with the 1 kHz loop for the parent's interpreter lock or CPU time on its thread.
It ignores SIGINT/SIGTERM (a Ctrl-C reaches the whole process group; the parent decides
when the session ends) and finishes the file when the parent says so over the pipe, or
when the pipe reaches EOF because the parent died: then it writes everything the dead
process had stored (its memory stays mapped here), so even a SIGKILLed rig leaves a
finished file that lacks nothing it logged.

Run as ``python -m rig.session.writer_proc FD`` by SessionWriter, FD one end of a socket
pair. Light imports only (no scipy/matplotlib): it starts in ~0.2 s.
"""
from __future__ import annotations

import os
import signal
import struct
import sys
import time
from multiprocessing.connection import Connection
from typing import Any, Iterator

import numpy as np

from rig.control.records import TICK_FIELDS
from rig.session import live as L
from rig.session import schema as S
from rig.session import shm
from rig.output import OutputRefused, create_temp, publish, publish_beside
from rig.session.mcapfile import McapFile, group_levels

FEED_FRAMES = 4096         # frames / tick rows per batch to the file and the live view
ORPHANED = "unknown: the rig process ended without closing the session (killed?)"
_EVENT_HEAD = struct.Struct("<BQHIQQ")


def open_session_mcap(stream, chunk_size: int, real: bool = False) -> tuple[McapFile, dict[str, int]]:
    """An MCAP file with the session's ros2msg schemas and CDR channels; topic → channel id.

    ``real``: a real-clock session, compressed harder (mcapfile.REALTIME_GROUP_LEVELS): its writer
    has idle CPU to spare, while a lockstep session's close time is what a sweep waits on."""
    mcap = McapFile(stream, S.PROFILE, chunk_size, group_levels=group_levels(real))
    sids = {name: mcap.add_schema(name, S.SCHEMA_ENCODING, text.encode()) for name, text in S.SCHEMAS.items()}
    return mcap, {topic: mcap.add_channel(topic, S.MESSAGE_ENCODING, sids[name])
                  for topic, name in S.TOPIC_SCHEMAS.items()}


class FrameLog:
    """Frames (RING_DTYPE rows) → CDR message records with causal, monotonic log times.

    Log times: real clock, when the rig saw the frame (its wall clock, never decreasing);
    lockstep, the simulated timeline start + k·T of the tick in which the rig saw it (a
    SYNC and its answers share their tick's time; an answer read at the next tick's start
    gets that tick's). Never before its request, never decreasing. (Spreading a tick's
    frames 1 ns apart would cost 3.5 bytes per frame after zstd.) Sequence numbers run
    1, 2, ... per channel, so a reader finds a missing or repeated chunk."""

    def __init__(self, mcap: McapFile, ch: dict[str, int], real: bool, start_ns: int, period_ns: int) -> None:
        self.mcap, self.real, self.start_ns, self.period_ns = mcap, real, start_ns, period_ns
        self.classic = (ch[S.TOPIC_TX], ch[S.TOPIC_RX])
        self.fd = (ch[S.TOPIC_FD_TX], ch[S.TOPIC_FD_RX])
        self.seq = {self.classic: (0, 0), self.fd: (0, 0)}
        self.last_log = 0
        self.count = 0

    def log_times(self, ring: np.ndarray) -> np.ndarray:
        n = len(ring)
        if self.real:
            log = np.round(ring["wall"] * 1e9).astype(np.int64)
        else:
            log = self.start_ns + ring["k"].astype(np.int64) * self.period_ns
        np.maximum.accumulate(np.maximum(log, self.last_log), out=log)
        if n:
            self.last_log = int(log[-1])
        return log

    def add(self, records: bytes) -> np.ndarray:
        ring = np.frombuffer(records, S.RING_DTYPE)
        if not len(ring):
            return np.zeros(0, np.int64)
        log = self.log_times(ring)
        fd = ring["n"] > 8
        if not fd.any():
            self._add(ring, log, self.classic, False)
        else:                               # runs of classic and FD frames, in order
            cuts = np.flatnonzero(np.diff(fd.astype(np.int8))) + 1
            for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(ring)]):
                self._add(ring[a:b], log[a:b], self.fd if fd[a] else self.classic, bool(fd[a]))
        self.count += len(ring)
        return log

    def _add(self, ring: np.ndarray, log: np.ndarray, channels: tuple[int, int], fd: bool) -> None:
        step = max(1, self.mcap.chunk_size // (S.FD_FRAME_REC if fd else S.FRAME_REC).itemsize)
        for a in range(0, len(ring), step):        # chunks close near chunk_size, whatever the batch size
            self._add_piece(ring[a:a + step], log[a:a + step], channels, fd)

    def _add_piece(self, ring: np.ndarray, log: np.ndarray, channels: tuple[int, int], fd: bool) -> None:
        seq0 = self.seq[channels]
        data, seq1 = S.frame_records(ring, channels, seq0, log, fd=fd)
        self.seq[channels] = seq1
        counts = {channels[0]: seq1[0] - seq0[0], channels[1]: seq1[1] - seq0[1]}
        self.mcap.add_records("frames", data, counts, int(log[0]), int(log[-1]))


class SessionFile:
    """One session's MCAP file: metadata up front, then frames/events/ticks as they come."""

    def __init__(self, path: str, setup: dict[str, Any]) -> None:
        # written under a temporary name beside ``path`` and renamed by finish() (rig.output's rule)
        self.path = path
        self.publish = setup.get("publish", {"flag": "--out", "force": False})
        self.made_dir = not os.path.isdir(os.path.dirname(path) or ".")   # removed again if nothing is kept
        self.file, self.tmp = create_temp(path)
        self.real = setup["clock"] == "real"
        self.mcap, self.ch = open_session_mcap(self.file, setup["chunk_size"], self.real)
        self.start_ns, self.period_ns = setup["start_ns"], setup["period_ns"]
        self.sync_id = setup["sync_id"]
        for name, data in setup["metadata"].items():
            self.mcap.add_metadata(name, data)
        for name, (media, data) in setup["attachments"].items():
            self.mcap.add_attachment(self.start_ns, self.start_ns, name, media, data)
        self.frame_log = FrameLog(self.mcap, self.ch, self.real, self.start_ns, self.period_ns)
        self.sync_ns: dict[int, int] = {}
        self.event_seq = 0
        self.last_tick_log = self.last_event_log = 0
        self.events = self.ticks = 0

    @property
    def frames(self) -> int:
        return self.frame_log.count

    def frames_from(self, records: bytes) -> None:
        """Frames packed as schema.FRAME_RECORD, in the order the rig saw them."""
        log = self.frame_log.add(records)
        if self.real and len(log):          # a real-clock tick is logged at its SYNC
            ring = np.frombuffer(records, S.RING_DTYPE)
            sync = np.flatnonzero((ring["id"] == self.sync_id) & ((ring["flags"] & (S.F_TX | S.F_EXT)) == S.F_TX))
            self.sync_ns.update(zip(ring["k"][sync].tolist(), log[sync].tolist()))

    def events_from(self, events: list[tuple]) -> None:
        ch = self.ch[S.TOPIC_EVENT]
        out = bytearray()
        t0 = t1 = None
        for wall, t, kind, data in events:
            log = round(wall * 1e9) if self.real else self.start_ns + round(t * 1e9)
            log = self.last_event_log = max(log, self.last_event_log)
            self.event_seq += 1
            payload = S.encode_event(t, kind, data)
            out += _EVENT_HEAD.pack(0x05, 22 + len(payload), ch, self.event_seq, log, log) + payload
            t0 = log if t0 is None else t0
            t1 = log
            self.events += 1
        if out:
            self.mcap.add_records("events", bytes(out), {ch: len(events)}, t0, t1)

    def tick_rows(self, first: int, raw: dict[str, bytes]) -> None:
        # (the timing columns arrive on the file's grid: SharedFeed.take quantises them)
        columns = {name: np.frombuffer(raw[name], dtype=dtype) for name, dtype in TICK_FIELDS.items()}
        n = len(columns["t"])
        if not n:
            return
        ks = np.arange(first, first + n, dtype=np.int64)
        log = self.start_ns + ks * self.period_ns
        if self.real:
            pop = self.sync_ns.pop
            log = np.array([pop(k, int(v)) for k, v in zip(ks.tolist(), log.tolist())], dtype=np.int64)
        np.maximum.accumulate(np.maximum(log, self.last_tick_log), out=log)
        self.last_tick_log = int(log[-1])
        ch = self.ch[S.TOPIC_TICK]
        step = max(1, self.mcap.chunk_size // S.TICK_REC.itemsize)
        for a in range(0, n, step):
            b = min(n, a + step)
            self.mcap.add_records("ticks", S.tick_records({k: v[a:b] for k, v in columns.items()}, first + a, ch,
                                                          log[a:b]), {ch: b - a}, int(log[a]), int(log[b - 1]))
        self.ticks += n

    def flush(self) -> None:
        self.mcap.flush()

    def discard(self) -> None:
        """Remove the temporary file (and the folder made for it): the run leaves no session."""
        try:
            self.file.close()
        except OSError:
            pass
        self.tmp.unlink(missing_ok=True)
        if self.made_dir:
            try:
                os.rmdir(self.tmp.parent)
            except OSError:
                pass                        # something else is in it now

    @property
    def logged_nothing(self) -> bool:
        """No frame, event or tick: the run never reached its bus (nothing happened to record)."""
        return self.frames == 0 and self.events == 0 and self.ticks == 0

    def finish(self, result: dict[str, str], keep_empty: bool = True) -> bool:
        """Finish the file and give it its name; unless ``keep_empty``, a session that logged nothing
        is deleted instead (returns False then). If the name was taken meanwhile (without --force),
        the session gets a free name beside it (``path`` says which). The temporary file stays only
        if finishing it failed: it is what is left of the run, torn but readable to its last chunk."""
        # the file is closed however this ends: the process leaves by os._exit (no interpreter
        # teardown), which would otherwise drop what a failed finish left in the file's buffer
        try:
            self.mcap.add_metadata(S.META_RESULT, result)
            self.mcap.finish()
            self.file.flush()
            os.fsync(self.file.fileno())
        except BaseException:
            try:
                self.file.close()
            except OSError:
                pass                        # the first error is the one reported
            raise
        self.file.close()
        if self.logged_nothing and not keep_empty:
            self.discard()
            return False
        try:
            publish(self.tmp, self.path, self.publish["flag"], self.publish["force"])
        except OutputRefused:
            self.path = str(publish_beside(self.tmp, self.path))
        return True


class SharedFeed:
    """The writer process's side of rig/session/shm.py: takes what the rig's loop stored.

    Frames and events up to the heads read at the start of a take, then the tick rows that
    are final: shm.TICK_LAG ticks behind the loop while it runs (their status/truth frames are
    in), all of them at close() (``ROWS_FINAL``), or every completed tick when the rig
    process died. The counters are read before the data, rows after frames (a real-clock
    row is logged at its SYNC frame's time)."""

    def __init__(self, layout: shm.Layout, block: Any, tick_block: Any) -> None:
        self.layout, self.block, self.tick_block = layout, block, tick_block
        self.ctr = shm.counters(self.block)
        view = memoryview(self.block)
        self.ring = view[layout.ring_offset:layout.ring_offset + layout.ring_bytes]
        self.event_ring = view[layout.event_offset:layout.event_offset + layout.event_bytes]
        self.columns = layout.columns(self.tick_block)
        self.rows = 0
        self.max_backlog = 0

    def _events(self) -> list[tuple]:
        ctr = self.ctr
        tail, head = ctr[shm.EVENT_TAIL], ctr[shm.EVENT_HEAD]
        if head == tail:
            return []
        data = shm.get_bytes(self.event_ring, tail, head - tail)
        ctr[shm.EVENT_TAIL] = head
        return [shm.unpack_event(p) for p in shm.split_events(data)]

    def take(self, mode: str, piece: int = FEED_FRAMES) -> Iterator[tuple[bytes, list, int, dict | None]]:
        """Batches (frames, events, first row, columns or None); ``mode`` "run", "close" or "orphan"."""
        ctr, size, cap = self.ctr, S.FRAME_RECORD.size, self.layout.capacity
        if mode == "close":
            stop = ctr[shm.ROWS_FINAL]
        else:
            ticks = ctr[shm.TICKS]
            stop = ticks - shm.TICK_LAG if mode == "run" else ticks
        head = ctr[shm.FRAME_HEAD]            # after the tick count: the rows' SYNC frames are in
        stop = max(self.rows, min(stop, cap))
        events = self._events()
        tail = ctr[shm.FRAME_TAIL]
        self.max_backlog = max(self.max_backlog, head - tail)
        while tail < head or events or self.rows < stop:
            n = min(head - tail, piece)
            frames = shm.get_bytes(self.ring, tail * size, n * size) if n else b""
            tail += n
            ctr[shm.FRAME_TAIL] = tail        # after the copy: the loop may reuse the slots now
            first, columns = self.rows, None
            if tail == head and first < stop:
                last = min(stop, first + piece)
                # the timing columns at the file's precision (sub-ns clock noise dropped,
                # schema.quantise_timing), for the live view too: the same values
                columns = {name: (S.quantise_timing(col[first:last]) if name in S.TIMING_FIELDS
                                  else col[first:last]).tobytes() for name, col in self.columns.items()}
                self.rows = last
                ctr[shm.ROWS_TAKEN] = last
            yield frames, events, first, columns
            events = []

    @classmethod
    def from_fds(cls, layout: shm.Layout, block_fd: int, ticks_fd: int) -> "SharedFeed":
        """Map the rig's two blocks (inherited descriptors, closed here: the mappings stay)."""
        try:
            return cls(layout, shm.map_fd(block_fd, layout.block_bytes), shm.map_fd(ticks_fd, layout.ticks_bytes))
        finally:
            os.close(block_fd)
            os.close(ticks_fd)

    def counts(self) -> dict[str, str]:
        return {"dropped": str(self.ctr[shm.DROPPED]), "events_dropped": str(self.ctr[shm.EVENTS_DROPPED]),
                "max_backlog": str(self.max_backlog)}


def _await_subscriber(conn: Connection, live: "L.LiveServer", wait: float) -> None:
    """--live-wait: tell the rig (waiting in SessionWriter.wait_for_client) when a client has
    subscribed to /live/state or the wait is over; a message from the rig meanwhile (close: it
    was interrupted) ends the wait at once, and the main loop takes that message."""
    deadline = time.monotonic() + wait
    while not live.subscribed.wait(0.05):
        if conn.poll(0) or time.monotonic() >= deadline:
            break
    if not conn.poll(0):
        try:
            conn.send(("subscribed", live.subscribed.is_set()))
        except OSError:
            pass                    # the rig is gone: the main loop sees EOF and finishes


def child_main(conn: Connection, path: str | None, setup: dict[str, Any]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    out: SessionFile | L.NoFile | None = None
    try:
        mem = setup["shm"]
        feed = SharedFeed.from_fds(shm.Layout(mem["ring_frames"], mem["capacity"], mem["event_bytes"]),
                          mem["block_fd"], mem["ticks_fd"])
        out = SessionFile(path, setup) if path is not None else L.NoFile()   # None: live only
        live = L.start(setup)                                                  # None without --live
    except BaseException as exc:     # cannot create/write the file: tell the parent, which raises
        if isinstance(out, SessionFile):
            out.discard()            # e.g. the live port is taken: no run, no file
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except OSError:
            pass                    # the rig is gone too: nothing to tell
        return
    try:
        conn.send(("ready", {"pid": os.getpid(), "live_port": live.port if live else None}))
    except OSError:
        pass        # the rig is gone already (Ctrl-C in its start-up): the loop below sees EOF and finishes
    if live is not None and setup["live"]["options"].get("wait", 0.0) > 0:
        _await_subscriber(conn, live, setup["live"]["options"]["wait"])
    cpu0 = time.process_time()               # the work, not the start-up imports
    flush_every, poll = setup["flush_interval"], setup["poll"]
    last_flush = time.monotonic()
    result: dict[str, str] = {"reason": ORPHANED}
    parent_stats: dict[str, str] = {}
    keep_empty = False                       # the rig died: a session that logged nothing is not kept
    error = ""

    def write(mode: str) -> bool:
        """Everything new in the shared memory to the file (and the live view); True: a backlog."""
        full = False
        for frames, events, first, columns in feed.take(mode):
            full = full or len(frames) == FEED_FRAMES * S.FRAME_RECORD.size
            if frames:
                out.frames_from(frames)
            if events:
                out.events_from(events)
            if columns is not None:
                out.tick_rows(first, columns)
            if live is not None:
                live.batch(frames, events, first, columns)
        return full

    try:
        mode, wait = "orphan", poll
        while True:
            if conn.poll(wait):
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    break                        # the parent died: finish with what it stored
                if msg[0] == "close":
                    _, res, parent_stats, keep_empty = msg
                    result = res or {"reason": "unknown (no result recorded)"}
                    mode = "close"
                    break
            wait = 0.0 if write("run") else poll   # behind (lockstep): take the next pieces at once
            now = time.monotonic()
            if now - last_flush >= flush_every:   # a crash of this process loses at most this much
                out.flush()
                last_flush = now
        write(mode)
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
    stats = {"frames": str(out.frames), "ticks": str(out.ticks), "events": str(out.events),
             "writer_cpu_s": f"{time.process_time() - cpu0:.3f}", "writer_error": error, **parent_stats,
             **feed.counts()}
    kept = path is not None
    try:
        kept = out.finish({**result, **stats}, keep_empty) is not False and path is not None
    except BaseException as exc:
        error = error or f"{type(exc).__name__}: {exc}"
    stats["kept"] = "1" if kept else "0"
    if path is not None and getattr(out, "path", path) != path:
        stats["path"] = out.path                # its name was taken while it ran: kept beside it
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


def keep_off_loop_cpu(cpus: list[int]) -> None:
    """Run on ``cpus`` (all but the loop's), before any thread starts: the live server's threads
    inherit it. On a CPU of its own the loop never has to preempt the writer to wake, nor share
    a cache with it. Best effort: a refusal (a container's cpuset) leaves the writer where it was."""
    try:
        os.sched_setaffinity(0, cpus)
    except (AttributeError, OSError, ValueError):
        pass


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
    if setup.get("cpus"):
        keep_off_loop_cpu(setup["cpus"])
    child_main(conn, path, setup)
    return 0


if __name__ == "__main__":
    code = main(sys.argv)
    # the file is finished and closed, the parent has its answer: exit without the interpreter's
    # teardown (freeing every module and array: ~30 ms that the rig's close() waited for)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
