"""SessionWriter: the MCAP session log, a SessionSink whose I/O runs on its own thread.

The 1 kHz loop calls frame()/tick()/event(); each is an append to a deque (frames copy the
fields of the reused driver Message objects) or an integer store. The writer thread wakes
every ``poll`` s, drains the deque, encodes the tick rows straight from the loop's
TickRecords (a row is final a few ticks after it was written, when its late status/truth
frames are in) and closes an MCAP chunk every ``flush_interval`` s (or 64 KiB), so a
killed process loses at most that much plus one poll. close() drains everything, adds the
run's result and finishes the file (summary, indexes, footer).

Python threads share one interpreter lock: a writer that encoded for milliseconds at a
stretch would delay the loop thread by as much. So the writer works in bursts of at most
BURST_S and then sleeps YIELD_S (zstd compression and file writes release the lock).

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
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from ..config import CONFIG_FILES, RigConfig
from ..records import TickRecords
from . import schema as S
from .mcapfile import CHUNK_SIZE, library_id, open_writer

if TYPE_CHECKING:
    from ..loop import RunResult

TICK_LAG = 5               # rows this many ticks behind the loop are final (their status/truth frames are in)
BURST_S = 0.0003           # the writer holds the interpreter (GIL) at most this long at a stretch ...
YIELD_S = 0.0001           # ... then sleeps this long, so the loop thread never waits on it for more
TICK_BLOCK = 64            # rows encoded per step
_EVENT = 2                 # queue tag of events (frames are tagged with tx: True/False)
_REPO = Path(__file__).resolve().parents[2]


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
        c = cfg.control
        self.clock = c.loop.clock
        self.period_ns = round(c.loop.period * 1e9)
        self.flush_interval, self.poll = flush_interval, poll
        self._name_of = {codec.cob_id: name for name, codec in cfg.layout.codecs.items()}.get
        self._sync_id = cfg.layout.sync.cob_id
        self._file = open(self.path, "wb")
        self._mcap, self._ch = open_writer(self._file, chunk_size)
        self.start_ns = time.time_ns()
        start = _dt.datetime.fromtimestamp(self.start_ns / 1e9, _dt.timezone.utc)
        self._mcap.add_metadata(S.META_SESSION, {
            "format": S.FORMAT, "format_version": S.FORMAT_VERSION,
            "scheme": c.sensing.scheme, "clock": self.clock, "period": repr(c.loop.period),
            "duration": repr(c.loop.duration), "iface": iface or "embedded",
            "start_time": start.isoformat(), "start_ns": str(self.start_ns),
            "host": socket.gethostname(), "platform": platform.platform(),
            "software": S.to_json(software_version()), "argv": S.to_json(argv if argv is not None else sys.argv),
            "overrides": S.to_json(overrides or {}), "config_dir": str(cfg.config_dir),
        })
        self._mcap.add_metadata(S.META_CONFIG, {"resolved": S.to_json(cfg.resolved())})
        for name in CONFIG_FILES:
            if name in cfg.files:
                self._mcap.add_attachment(self.start_ns, self.start_ns, f"configs/{name}", "application/yaml",
                                          cfg.files[name].encode("utf-8"))
        # hot-path state
        self._q: deque = deque()
        self._max = max_backlog
        self._ticks = 0
        self.dropped = 0
        # writer-thread state
        self._records: TickRecords | None = None
        self._sync_ns: dict[int, int] = {}
        self._rows = 0
        self._seq = dict.fromkeys(self._ch.values(), 0)
        self.frames_written = self.events_written = self.max_backlog = 0
        self.cpu_s = 0.0
        self.error: BaseException | None = None
        self._result: dict[str, Any] | None = None
        self._stop = threading.Event()
        self._burst_end = 0.0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="session-writer")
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
        """Give the writer the loop's per-tick arrays (read by the writer thread only)."""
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

    # -- the writer thread --
    def _run(self) -> None:
        cpu0 = time.thread_time()
        last_flush = time.monotonic()
        main = threading.main_thread()
        try:
            while True:
                # a main thread that ended without close() (an uncaught error) still gets its file finished
                stopping = self._stop.wait(self.poll) or not main.is_alive()
                self._drain()
                self._write_ticks(final=stopping)
                if stopping:
                    break
                now = time.monotonic()
                if now - last_flush >= self.flush_interval:
                    self._mcap.flush()
                    last_flush = now
        except BaseException as exc:     # disk full, ...: stop logging, never disturb the loop
            self.error = exc
            self._max = 0
        finally:
            self.cpu_s = time.thread_time() - cpu0
            self._finish()

    def _log_ns(self, wall: float, k: int) -> int:
        return round(wall * 1e9) if self.clock == "real" else self.start_ns + k * self.period_ns

    def _pace(self) -> None:
        """Between units of work: past the burst budget, sleep so the loop thread can run."""
        if time.perf_counter() > self._burst_end:
            time.sleep(YIELD_S)
            self._burst_end = time.perf_counter() + BURST_S

    def _drain(self) -> None:
        self._burst_end = time.perf_counter() + BURST_S
        q, add, pace = self._q, self._mcap.add_message, self._pace
        n = 0
        self.max_backlog = max(self.max_backlog, len(q))
        ch_tx, ch_rx, ch_ev = self._ch[S.TOPIC_TX], self._ch[S.TOPIC_RX], self._ch[S.TOPIC_EVENT]
        seq, name_of, sync_id, encode_frame = self._seq, self._name_of, self._sync_id, S.encode_frame
        real = self.clock == "real"
        while q:
            n += 1
            if not n & 15:
                pace()
            item = q.popleft()
            tag = item[0]
            if tag is _EVENT:
                _, wall, t, kind, data, k = item
                log = round(wall * 1e9) if real else self.start_ns + round(t * 1e9)
                seq[ch_ev] += 1
                add(ch_ev, log, S.encode_event(t, kind, data), log, seq[ch_ev])
                self.events_written += 1
                continue
            tx, wall, ts, cob, ext, rtr, err, fd, brs, esi, dlc, data, k = item
            log = round(wall * 1e9) if real else self.start_ns + k * self.period_ns
            if tx and cob == sync_id and not ext:
                self._sync_ns[k] = log
            ch = ch_tx if tx else ch_rx
            seq[ch] += 1
            add(ch, log, encode_frame(ts, cob, None if ext else name_of(cob), ext, rtr, err, fd, brs, esi, dlc,
                                      data), log, seq[ch])
            self.frames_written += 1

    def _write_ticks(self, final: bool) -> None:
        rec = self._records
        if rec is None:
            return
        stop = rec.n if final else min(self._ticks - TICK_LAG, rec.capacity)
        if stop <= self._rows:
            return
        ch = self._ch[S.TOPIC_TICK]
        add, sync_ns = self._mcap.add_message, self._sync_ns
        base, period = self.start_ns, self.period_ns
        real = self.clock == "real"
        for first in range(self._rows, stop, TICK_BLOCK):
            last = min(first + TICK_BLOCK, stop)
            for k, payload in enumerate(S.encode_ticks(rec.columns, first, last), start=first):
                log = sync_ns.pop(k, None) if real else None
                if log is None:
                    log = base + k * period
                add(ch, log, payload, log, k + 1)
            self._rows = last
            self._pace()

    def _finish(self) -> None:
        try:
            stats = {"frames": str(self.frames_written), "ticks": str(self._rows),
                     "events": str(self.events_written), "dropped": str(self.dropped),
                     "max_backlog": str(self.max_backlog), "writer_cpu_s": f"{self.cpu_s:.3f}",
                     "writer_error": "" if self.error is None else repr(self.error)}
            self._mcap.add_metadata(S.META_RESULT, {**(self._result or {"reason": "unknown (no result recorded)"}),
                                                    **stats})
            self._mcap.finish()
        except BaseException as exc:
            self.error = self.error or exc
        finally:
            try:
                self._file.flush()
                os.fsync(self._file.fileno())
            except OSError:
                pass
            self._file.close()
