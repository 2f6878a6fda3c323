"""SessionWriter: the MCAP session log, a SessionSink that keeps all the work off the hot path.

The 1 kHz loop calls frame()/tick()/event(); each is an append to a deque (frames copy the
fields of the reused driver Message objects) or an integer store. A feeder thread wakes
every ``poll`` s, takes what the deque holds plus the tick rows that are final (a row is
final a few ticks after it was written, when its late status/truth frames are in), and
sends them, pickled, to the writer process (writer_proc.py), which encodes JSON, builds
zstd MCAP chunks (64 KiB, or every ``flush_interval`` s) and writes the file.

Why a process: Python threads share one interpreter lock, and measured on a busy 2-core
machine a writer *thread* (bursts capped at 0.3 ms) tripled the loop's missed deadlines,
while a separate process using the same CPU did not change them. The feeder holds the
lock only to pop and pickle (C code, ~0.1 ms per 20 ms batch).

If the rig process dies, the writer process sees the pipe close and finishes the file
with everything it received (at most one poll is lost); if both die, the file is torn but
readable up to its last complete chunk. close() drains everything, adds the run's result
and finishes the file (summary, indexes, footer).

Log times: in ``real`` clock mode the wall clock (frames: when the rig sent/received them;
ticks: their SYNC); in lockstep (``sim``) the simulated timeline start + k·T, so Foxglove
shows a lockstep session at its true 1 kHz pace. Each frame also keeps its bus timestamp.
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
from .mcapfile import CHUNK_SIZE, library_id

if TYPE_CHECKING:
    from ..loop import RunResult

TICK_LAG = 5               # rows this many ticks behind the loop are final (their status/truth frames are in)
FEED_ITEMS = 256           # the feeder pops and pickles at most this many items (~0.1 ms) ...
FEED_PAUSE_S = 0.0002      # ... then sleeps, so it never holds the loop's interpreter lock for long
_EVENT = 2                 # queue tag of events (frames are tagged with tx: True/False); = writer_proc.EVENT
_REPO = Path(__file__).resolve().parents[2]
_START_TIMEOUT_S = 60.0


def _start_writer_process() -> tuple[subprocess.Popen, Connection]:
    """``python -m rig.session.writer_proc`` on one end of a socket pair (a plain subprocess, not
    multiprocessing's spawn, which would re-run the caller's main script in the child)."""
    ours, theirs = socket.socketpair()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        proc = subprocess.Popen([sys.executable, "-m", "rig.session.writer_proc", str(theirs.fileno())],
                                pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                env=env, close_fds=True)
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
    """Logs one run to ``path``; pass it as the loop's sink, then attach() the loop's records."""

    def __init__(self, path: Path | str, cfg: RigConfig, *, iface: str | None = None,
                 overrides: dict[str, dict[str, Any]] | None = None, argv: list[str] | None = None,
                 flush_interval: float = 0.25, poll: float = 0.02, max_backlog: int = 4_000_000,
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        open(self.path, "wb").close()             # fail here, in the caller, if it cannot be written
        c = cfg.control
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
                "overrides": S.to_json(overrides or {}), "config_dir": str(cfg.config_dir)},
            S.META_CONFIG: {"resolved": S.to_json(cfg.resolved())},
        }
        setup = {"chunk_size": chunk_size, "flush_interval": flush_interval, "clock": c.loop.clock,
                 "start_ns": self.start_ns, "period_ns": round(c.loop.period * 1e9),
                 "names": {codec.cob_id: name for name, codec in cfg.layout.codecs.items()},
                 "sync_id": cfg.layout.sync.cob_id, "metadata": metadata,
                 "attachments": {f"configs/{n}": ("application/yaml", cfg.files[n].encode("utf-8"))
                                 for n in CONFIG_FILES if n in cfg.files}}
        self._proc, self._conn = _start_writer_process()
        try:
            self._conn.send((str(self.path), setup))
            if not self._conn.poll(_START_TIMEOUT_S):
                raise OSError(f"session writer process did not start in {_START_TIMEOUT_S:g} s")
            kind, info = self._conn.recv()
        except (OSError, EOFError) as exc:
            self._proc.kill()
            self._proc.wait()
            raise OSError(f"session writer process failed to start: {exc}") from None
        if kind != "ready":
            self._proc.wait()
            raise OSError(info)
        # hot-path state
        self._q: deque = deque()
        self._max = max_backlog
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

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the hot path: an append or a store, nothing else --
    def frame(self, msg: can.Message, tx: bool) -> None:
        q = self._q
        if len(q) >= self._max:
            self.dropped += 1
            return
        now = time.time()
        q.append((tx, now, now if tx else msg.timestamp, msg.arbitration_id, msg.is_extended_id,
                  msg.is_remote_frame, msg.is_error_frame, msg.is_fd, msg.bitrate_switch,
                  msg.error_state_indicator, msg.dlc, bytes(msg.data), self._ticks))

    def tick(self, k: int) -> None:
        self._ticks = k + 1

    def event(self, t: float, kind: str, **data: Any) -> None:
        if len(self._q) >= self._max:
            self.dropped += 1
            return
        self._q.append((_EVENT, time.time(), t, kind, data, self._ticks))

    # -- the feeder thread --
    def _send_batches(self, final: bool) -> None:
        """What the deque holds and the final tick rows, in pieces of FEED_ITEMS items/rows."""
        q, send = self._q, self._conn.send
        self.max_backlog = max(self.max_backlog, len(q))
        popleft = q.popleft
        rec = self._records
        stop = self._rows
        if rec is not None:
            stop = rec.n if final else max(self._rows, min(self._ticks - TICK_LAG, rec.capacity))
        pending = len(q)      # what arrives meanwhile waits for the next round (keeps frames before rows)
        while pending or self._rows < stop:
            items = [popleft() for _ in range(min(pending, FEED_ITEMS))]
            pending -= len(items)
            columns, first = None, self._rows
            if not pending and first < stop:
                last = min(stop, first + FEED_ITEMS)
                columns = {name: col[first:last].copy() for name, col in rec.columns.items()}
                self._rows = last
            send(("batch", items, first, columns))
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
            self._max = 0
        finally:
            conn.close()
            self._proc.wait()
