"""SessionWriter: the MCAP session log, a SessionSink that keeps all the work off the hot path.

The 1 kHz loop calls frame()/tick()/event(); each is an append to a deque (frames copy the
fields of the reused driver Message objects) or an integer store. A feeder thread wakes
every ``poll`` s, takes the frames from a preallocated ring and the tick rows that are final (a row is
final a few ticks after it was written, when its late status/truth frames are in), and
sends them, pickled, to the writer process (writer_proc.py), which encodes CDR (numpy, a
batch at a time), builds zstd MCAP chunks (4 MiB, or every ``flush_interval`` s) and
writes the file.

Why a process: Python threads share one interpreter lock, and measured on a busy 2-core
machine a writer *thread* (bursts capped at 0.3 ms) tripled the loop's missed deadlines,
while a separate process using the same CPU did not change them. In real-clock sessions
the writer process runs at SCHED_IDLE priority (it has slack; the loop and the simulated
device have deadlines). The feeder holds the lock only to copy the ring and tick rows
(C code, tens of µs per 50 ms).

If the rig process dies, the writer process sees the pipe close and finishes the file
with everything it received (at most one poll, 50 ms, is lost); if both die, the file is torn but
readable up to its last complete chunk. close() drains everything, adds the run's result
and finishes the file (summary, indexes, footer).

Log times: in ``real`` clock mode the wall clock (frames: when the rig sent/received them;
ticks: their SYNC); in lockstep (``sim``) the simulated timeline start + k·T (a SYNC
and its answers share their tick's time), so Foxglove shows a lockstep session at
its true 1 kHz pace. Each frame also keeps its bus timestamp: for a sent frame the instant
before it was sent (rig/sink.py TappedBus), so no answer is stamped before its request.
"""
from __future__ import annotations

import datetime as _dt
import os
import platform
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from ..config import CONFIG_FILES, RigConfig
from ..records import TickRecords
from . import schema as S
from .live import LiveError, LiveOptions, live_setup
from .mcapfile import CHUNK_SIZE, library_id

if TYPE_CHECKING:
    from ..loop import RunResult

TICK_LAG = 5               # rows this many ticks behind the loop are final (their status/truth frames are in)
RING_FRAMES = 1 << 18      # frames the ring holds (24 MB: ~50 s of real-clock traffic if the idle-priority
                           # writer gets no CPU at all; past that frames are dropped and counted)
FEED_FRAMES = 4096         # the feeder sends at most this many frames / tick rows at a time ...
FEED_PAUSE_S = 0.0002      # ... and sleeps between such pieces, so it never holds the interpreter lock long
FULL_WAIT_S = 0.0005       # lockstep only: a full ring makes the loop wait (no deadlines, and no gaps)
FLUSH_REAL_S = 0.25        # real clock: a crash of the writer loses at most this much
FLUSH_SIM_S = 2.0          # lockstep (wall s): the run is deterministic, a re-run recovers it
_REPO = Path(__file__).resolve().parents[2]
_START_TIMEOUT_S = 60.0


def _start_writer_process(extra_fds: tuple[int, ...] = ()) -> tuple[subprocess.Popen, Connection]:
    """``python -m rig.session.writer_proc`` on one end of a socket pair (a plain subprocess, not
    multiprocessing's spawn, which would re-run the caller's main script in the child);
    ``extra_fds`` are inherited too (the live-tuning pipe)."""
    ours, theirs = socket.socketpair()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        proc = subprocess.Popen([sys.executable, "-m", "rig.session.writer_proc", str(theirs.fileno())],
                                pass_fds=[theirs.fileno(), *extra_fds], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, env=env, close_fds=True)
    finally:
        theirs.close()
    return proc, Connection(ours.detach())


def software_version() -> dict[str, str]:
    """rig's version (package and, in a git checkout, the commit) and its main libraries'."""
    out = {"rig": library_id(), "python": platform.python_version(), "python_can": can.__version__}
    if (_REPO / ".git").exists():
        try:
            commit = subprocess.run(["git", "-C", str(_REPO), "rev-parse", "HEAD"], capture_output=True,
                                    text=True, timeout=5).stdout.strip()
            dirty = subprocess.run(["git", "-C", str(_REPO), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=5).stdout.strip()
            if commit:
                out["git_commit"] = commit + ("-dirty" if dirty else "")
        except (OSError, subprocess.SubprocessError):
            pass
    return out


def default_session_path(scheme: str, directory: Path | str = "sessions") -> Path:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    return Path(directory) / f"{stamp}_{scheme.replace('+', '-')}.mcap"


class SessionWriter:
    """Logs one run to ``path``; pass it as the loop's sink, then attach() the loop's records.

    ``live``: the writer process also serves the session over the Foxglove WebSocket protocol
    (rig/session/live.py); with ``path`` None it does only that. With ``live.tune`` the
    writer's ``tuning`` inbox carries the accepted parameter changes to the loop.
    """

    def __init__(self, path: Path | str | None, cfg: RigConfig, *, iface: str | None = None,
                 overrides: dict[str, dict[str, Any]] | None = None, settings: dict[str, Any] | None = None,
                 argv: list[str] | None = None,
                 flush_interval: float | None = None, poll: float = 0.05, ring_frames: int = RING_FRAMES,
                 chunk_size: int = CHUNK_SIZE, live: LiveOptions | None = None) -> None:
        if ring_frames < 1 or ring_frames & (ring_frames - 1):
            raise ValueError("ring_frames must be a power of two")
        self.path = Path(path) if path is not None else None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            open(self.path, "wb").close()         # fail here, in the caller, if it cannot be written
        c = cfg.control
        if flush_interval is None:      # lockstep: bigger chunks compress better; a re-run recovers a crash
            flush_interval = FLUSH_REAL_S if c.loop.clock == "real" else FLUSH_SIM_S
        self.poll = poll
        self.start_ns = time.time_ns()
        start = _dt.datetime.fromtimestamp(self.start_ns / 1e9, _dt.timezone.utc)
        metadata = {
            S.META_SESSION: {
                "format": S.FORMAT, "format_version": S.FORMAT_VERSION,
                "scheme": c.sensing.scheme, "clock": c.loop.clock, "period": repr(c.loop.period),
                "duration": repr(c.loop.duration), "iface": iface or "embedded",
                "start_time": start.isoformat(), "start_ns": str(self.start_ns),
                "host": socket.gethostname(), "platform": platform.platform(),
                "software": S.to_json(software_version()),
                "argv": S.to_json(argv if argv is not None else sys.argv),
                "overrides": S.to_json(overrides or {}), "set": S.to_json(settings or {}),
                "config_dir": str(cfg.config_dir),
                "frame_names": S.to_json({str(codec.cob_id): name for name, codec in cfg.layout.codecs.items()})},
            S.META_CONFIG: {"resolved": S.to_json(cfg.resolved())},
        }
        setup = {"chunk_size": chunk_size, "flush_interval": flush_interval, "clock": c.loop.clock,
                 "start_ns": self.start_ns, "period_ns": round(c.loop.period * 1e9),
                 "names": {codec.cob_id: name for name, codec in cfg.layout.codecs.items()},
                 "sync_id": cfg.layout.sync.cob_id, "metadata": metadata,
                 "idle_priority": c.loop.clock == "real",   # real time: the writer runs only on idle CPU
                 "attachments": {f"configs/{n}": ("application/yaml", cfg.files[n].encode("utf-8"))
                                 for n in CONFIG_FILES if n in cfg.files}}
        self.tuning = None
        tune_fd: tuple[int, ...] = ()
        if live is not None:
            setup["live"], self.tuning, tune_fd = live_setup(live, cfg)
        try:
            self._proc, self._conn = _start_writer_process(tune_fd)
        finally:
            for fd in tune_fd:
                os.close(fd)                    # the child's end of the tuning pipe (inherited by now)
        start_timeout = _START_TIMEOUT_S + (live.wait if live is not None else 0.0)
        try:
            self._conn.send((None if self.path is None else str(self.path), setup))
            if not self._conn.poll(start_timeout):
                raise OSError(f"session writer process did not start in {start_timeout:g} s")
            kind, info = self._conn.recv()
        except (OSError, EOFError) as exc:
            self._proc.kill()
            self._proc.wait()
            raise OSError(f"session writer process failed to start: {exc}") from None
        if kind != "ready":
            self._proc.wait()
            if info.startswith("LiveError: "):
                raise LiveError(info.removeprefix("LiveError: "))
            raise OSError(info)
        self.live_port: int | None = info.get("live_port") if isinstance(info, dict) else None
        # hot-path state: frames go into a preallocated ring of FRAME_RECORDs (no allocation per
        # frame; the loop thread alone advances _head, the feeder alone _tail), events into a deque
        self._ring = bytearray(ring_frames * S.FRAME_RECORD.size)
        self._ring[::4096] = bytes(len(range(0, len(self._ring), 4096)))   # fault its pages in now, not at 1 kHz
        self._wait_when_full = c.loop.clock == "sim"
        self._cap, self._mask, self._size = ring_frames, ring_frames - 1, S.FRAME_RECORD.size
        self._pack = S.FRAME_RECORD.pack_into
        self._head = self._tail = 0
        self._events: deque = deque()
        self._ticks = 0
        self.dropped = 0
        # feeder state and the writer's figures (filled in by close())
        self._records: TickRecords | None = None
        self._rows = 0
        self.frames_written = self.events_written = self.max_backlog = 0
        self.cpu_s = self.feeder_cpu_s = 0.0
        self.error: str | None = None
        self._result: dict[str, Any] | None = None
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._feed, name="session-feeder")
        self._thread.start()

    @property
    def ticks_written(self) -> int:
        return self._rows

    @property
    def ticks_seen(self) -> int:
        """Ticks the loop has completed so far (what a status line or a benchmark may read)."""
        return self._ticks

    # -- set-up and end, off the hot path --
    def attach(self, records: TickRecords) -> None:
        """Give the writer the loop's per-tick arrays (read by the feeder thread only)."""
        self._records = records

    def set_result(self, result: "RunResult") -> None:
        c = result.counters
        self._result = {"reason": result.reason, "exit_code": str(result.exit_code), "ticks": str(c.ticks),
                        "wall_time": repr(result.wall_time), "counters": S.to_json(vars(c))}

    def close(self) -> None:
        """Drain, write the result, finish the MCAP file. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join()
        if self.tuning is not None:
            self.tuning.close()

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the hot path: an append or a store, nothing else --
    def frame(self, msg: can.Message, tx: bool) -> None:
        h = self._head
        if h - self._tail >= self._cap and not self._room(h):
            self.dropped += 1
            return
        now = time.time()
        data = msg.data
        self._pack(self._ring, (h & self._mask) * self._size, now, msg.timestamp if msg.timestamp or not tx else now,
                   msg.arbitration_id, msg.is_extended_id | msg.is_remote_frame << 1 | msg.is_error_frame << 2
                   | msg.is_fd << 3 | msg.bitrate_switch << 4 | msg.error_state_indicator << 5 | tx << 6,
                   msg.dlc, len(data), self._ticks, data)
        self._head = h + 1

    def tick(self, k: int) -> None:
        self._ticks = k + 1

    def _room(self, h: int) -> bool:
        """The ring is full. Real clock: drop (never wait). Lockstep: wait for the feeder."""
        while self._wait_when_full and self._cap and self._thread.is_alive():
            time.sleep(FULL_WAIT_S)
            if h - self._tail < self._cap:
                return True
        return False

    def event(self, t: float, kind: str, **data: Any) -> None:
        self._events.append((time.time(), t, kind, data))

    # -- the feeder thread --
    def _take_frames(self, head: int, limit: int) -> bytes:
        """Copy up to ``limit`` frames from the ring (two slices where it wraps), then free them."""
        tail = self._tail
        n = min(head - tail, limit)
        start = (tail & self._mask) * self._size
        end = start + n * self._size
        ring = self._ring
        if end <= len(ring):
            out = bytes(ring[start:end])
        else:
            out = bytes(ring[start:]) + bytes(ring[:end - len(ring)])
        self._tail = tail + n
        return out

    def _send_batches(self, final: bool) -> None:
        """The frames and events so far, then the final tick rows, in pieces of FEED_FRAMES."""
        send = self._conn.send
        head = self._head          # what arrives meanwhile waits for the next round (keeps frames before rows)
        self.max_backlog = max(self.max_backlog, head - self._tail)
        events = [self._events.popleft() for _ in range(len(self._events))]
        rec = self._records
        stop = self._rows
        if rec is not None:
            stop = rec.n if final else max(self._rows, min(self._ticks - TICK_LAG, rec.capacity))
        while self._tail < head or events or self._rows < stop:
            frames = self._take_frames(head, FEED_FRAMES)
            columns, first = None, self._rows
            if self._tail == head and first < stop:
                last = min(stop, first + FEED_FRAMES)
                columns = {name: col[first:last].tobytes() for name, col in rec.columns.items()}
                self._rows = last
            send(("batch", frames, events, first, columns))
            events = []
            if self._tail < head or self._rows < stop:
                time.sleep(FEED_PAUSE_S)

    def _feed(self) -> None:
        cpu0 = time.thread_time()
        main = threading.main_thread()
        conn = self._conn
        try:
            while True:
                # a main thread that ended without close() (an uncaught error) still gets its file finished
                stopping = self._stop.wait(self.poll) or not main.is_alive()
                self._send_batches(final=stopping)
                if stopping:
                    break
            self.feeder_cpu_s = time.thread_time() - cpu0
            conn.send(("close", self._result, {"dropped": str(self.dropped), "max_backlog": str(self.max_backlog),
                                               "feeder_cpu_s": f"{self.feeder_cpu_s:.3f}"}))
            _, stats = conn.recv()
            self.frames_written = int(stats["frames"])
            self.events_written = int(stats["events"])
            self.cpu_s = float(stats["writer_cpu_s"])
            self.error = stats["writer_error"] or None
        except (OSError, EOFError, ValueError) as exc:   # the writer process died: stop logging
            self.error = f"session writer process lost: {exc!r}"
            self._cap = 0                       # the hot path now only counts what it drops
        finally:
            conn.close()
            self._proc.wait()
