"""SessionWriter: the MCAP session log, a SessionSink that keeps all the work off the hot path.

The 1 kHz loop calls frame()/tick()/event(); each is a store into memory shared with the
writer process (rig/session/shm.py): a frame's fields into a preallocated ring slot, an
event (its times, then its data as JSON) into a small byte ring, a counter. The tick rows need nothing at all: the
loop's TickRecords columns live in the shared memory (Recorder asks tick_columns() for them).
There is no logging thread in the rig process, no lock, no system call per frame or tick.
The writer process (writer_proc.py) wakes every ``poll`` s, copies what is new, the tick
rows that are final (a row is final TICK_LAG ticks after it was written, when its late
status/truth frames are in), encodes CDR (numpy, a batch at a time), builds zstd MCAP chunks
(4 MiB, or every ``flush_interval`` s), writes the file and serves the live view.

Why a process: Python threads share one interpreter lock, and measured on a busy 2-core
machine a writer *thread* (bursts capped at 0.3 ms) tripled the loop's missed deadlines,
while a separate process using the same CPU did not change them. Even the copying and
pickling a feeder thread did in the rig process (tens of µs per 50 ms) put the loop thread
waiting for the lock when it woke from its sleep; now the copying happens in the writer.
In real-clock sessions the writer process runs at SCHED_IDLE priority (it has slack; the
loop and the simulated device have deadlines).

Full rings: in real-clock runs a frame or event that does not fit is dropped and counted
(``dropped``, ``events_dropped``, also in the file's result); in lockstep the loop waits for
the writer process (no deadlines, and no gaps), unless that process is gone.

If the rig process dies, the writer process sees the pipe close and finishes the file with
everything the rig stored in the shared memory (frames, events, every completed tick's row);
if both die, the file is torn but readable up to its last complete chunk. The memory is
anonymous: no /dev/shm name outlives the processes. close() drains everything, adds the
run's result and finishes the file (summary, indexes, footer).

Log times: in ``real`` clock mode the wall clock (frames: when the rig sent/received them;
ticks: their SYNC); in lockstep (``sim``) the simulated timeline start + k·T (a SYNC
and its answers share their tick's time), so Foxglove shows a lockstep session at
its true 1 kHz pace. Each frame also keeps its bus timestamp: for a sent frame the instant
before it was sent (rig/control/sink.py TappedBus), so no answer is stamped before its request.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import socket
import subprocess
import sys
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import can
import numpy as np

from rig.config.files import CONFIG_FILES
from rig.config.load import RigConfig
from rig.control.realtime import loop_cpu
from rig.drivers.profiles import load_profile
from rig.control.records import TickRecords
from rig.drivers.inproc import receive_queue_of
from rig.output import check_file
from rig.session import schema as S
from rig.session import shm
from rig.session.live import LiveError, LiveOptions, live_setup
from rig.session.mcapfile import CHUNK_SIZE, library_id

if TYPE_CHECKING:
    from rig.control.loop import RunResult

TICK_LAG = shm.TICK_LAG    # rows this many ticks behind the loop are final (their status/truth frames are in)
RING_FRAMES = 1 << 18      # frames the ring holds (24 MB: ~50 s of real-clock traffic if the idle-priority
                           # writer gets no CPU at all; past that frames are dropped and counted)
FULL_WAIT_S = 0.0005       # lockstep only: a full ring makes the loop wait (no deadlines, and no gaps)
FLUSH_REAL_S = 2.0         # real clock: a crash of the writer process loses at most this much (the rig's
                           # death loses nothing); 4 reference periods a chunk: the file ~11 % smaller than
                           # at 0.25 s (docs/benchmarks.md, real-time session size)
FLUSH_SIM_S = 2.0          # lockstep (wall s): the run is deterministic, a re-run recovers it
_REPO = Path(__file__).resolve().parents[2]
_START_TIMEOUT_S = 60.0


def _jsonable(value: Any) -> Any:
    """What the event's JSON cannot hold as such: numpy scalars as numbers, the rest as text (the
    session file's event encoding, schema._plain, does the same)."""
    return value.item() if hasattr(value, "item") else str(value)


def _event_encoder() -> Callable[[Any], str]:
    """Event data crosses to the writer process as JSON text (data, not code: no pickle); NaN
    survives the trip. The C encoder built once is ~2x cheaper per event than json.dumps (which
    builds one per call); a cycle in the data raises RecursionError (event() then sends text)."""
    from json import encoder
    if encoder.c_make_encoder is None:
        return json.JSONEncoder(separators=(",", ":"), default=_jsonable).encode
    chunks = encoder.c_make_encoder(None, _jsonable, encoder.encode_basestring_ascii, None, ":", ",",
                                    False, False, True)
    return lambda value: "".join(chunks(value, 0))


_event_json = _event_encoder()
_now = time.time
assert shm.FRAME_HEAD == 0                     # WriterTap stores the head at index 0


def _start_writer_process(extra_fds: tuple[int, ...] = ()) -> tuple[subprocess.Popen, Connection]:
    """``python -m rig.session.writer_proc`` on one end of a socket pair (a plain subprocess, not
    multiprocessing's spawn, which would re-run the caller's main script in the child);
    ``extra_fds`` are inherited too (the live-tuning pipe)."""
    ours, theirs = socket.socketpair()
    env = dict(os.environ)
    env["PYTHONPATH"] = str(_REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    try:
        # -P: not the current directory first on sys.path (``-m`` would put it there), so a
        # ``rig/`` in the user's working directory (another checkout) does not replace this rig
        proc = subprocess.Popen([sys.executable, "-P", "-m", "rig.session.writer_proc", str(theirs.fileno())],
                                pass_fds=[theirs.fileno(), *extra_fds], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, env=env, close_fds=True)
    finally:
        theirs.close()
    return proc, Connection(ours.detach())


def _flags(msg: can.Message, tx: bool) -> int:
    """schema.FRAME_RECORD's flags byte of a frame (F_EXT ... F_TX)."""
    return (msg.is_extended_id | msg.is_remote_frame << 1 | msg.is_error_frame << 2 | msg.is_fd << 3
            | msg.bitrate_switch << 4 | msg.error_state_indicator << 5 | tx << 6)


class FrameRing:
    """The frame ring of the shared memory as the loop stores into it (schema.FRAME_RECORD slots):
    the writer's frame() and its tap share it. A small object of its own: its per-frame loads stay
    specialised (CPython 3.11 keeps at most 29 attributes inline; the writer has more)."""

    def __init__(self, ring: memoryview, ctr: memoryview, ring_frames: int, real: bool,
                 room: Callable[[Callable[[], bool]], bool]) -> None:
        self.ring, self.ctr, self.real = ring, ctr, real   # real clock: the log time is the rig's wall clock
        self.cap, self.mask, self.size = ring_frames, ring_frames - 1, S.FRAME_RECORD.size
        self.pack = S.FRAME_RECORD.pack_into
        self.head = self.tail = 0        # frames stored; the writer process's tail as last read
        self.ticks = 0                   # ticks completed: each frame's k
        self.dropped = 0
        self.room = room                 # SessionWriter._room: full ring → wait (lockstep) or drop

    def frame(self, msg: can.Message, tx: bool) -> None:
        """Store one frame's record (schema.FRAME_RECORD): the only place a record is made.

        Log time: the rig's wall clock in real clock; lockstep logs the frame's bus timestamp
        (k·T, no clock read), the wall clock for a sent frame that has none. The bus timestamp
        is the frame's; a sent frame without one gets the log time. A full ring: ``room``
        waits (lockstep) or the frame is dropped (counted)."""
        h = self.head
        if h - self.tail >= self.cap and not self.room(self.fits):
            self.drop()
            return
        ts = msg.timestamp
        now = _now() if self.real or not (ts or not tx) else ts
        data = msg.data
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd or msg.bitrate_switch \
                or msg.error_state_indicator:
            flags = _flags(msg, tx)
        else:
            flags = S.F_TX if tx else 0          # a plain data frame: _flags without its call
        pack = self.pack
        pack(self.ring, (h & self.mask) * self.size, now, ts if ts or not tx else now,
             msg.arbitration_id, flags, msg.dlc, len(data), self.ticks, data)
        self.head = h + 1
        self.ctr[shm.FRAME_HEAD] = h + 1        # after the record: the writer reads the head first

    def fits(self) -> bool:
        self.tail = self.ctr[shm.FRAME_TAIL]
        return self.head - self.tail < self.cap

    def drop(self) -> None:
        self.dropped += 1
        self.ctr[shm.DROPPED] = self.dropped


class WriterTap:
    """The loop's bus with a :class:`SessionWriter` logging every frame through
    :meth:`FrameRing.frame` (TappedBus's send/recv, two Python calls per frame instead of three)."""

    def __init__(self, bus: can.BusABC, frames: FrameRing) -> None:
        self.bus = bus
        self._bus_send, self._bus_recv, self._store = bus.send, bus.recv, frames.frame
        # the in-process wire's receive buffer: what is queued is taken without a call (None: recv)
        queue = receive_queue_of(bus)
        self._on_wire = queue is not None
        self._queue = () if queue is None else queue     # () is never true: every frame comes via recv
        self.channel_info = getattr(bus, "channel_info", "")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        # the send instant is the sent frame's bus timestamp in the log: an answer that a device
        # gives inside send() (the in-process wire) is then never stamped before its request
        msg.timestamp = _now()
        send = self._bus_send             # (callables the instance holds are called through locals:
        send(msg, timeout)                # CPython 3.11 does not specialise such a call)
        store = self._store
        store(msg, True)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        q = self._queue
        if q:
            msg = q.popleft()
        elif timeout == 0.0 and self._on_wire:
            return None                         # the wire's queue is empty: so is its recv(0.0)
        else:
            recv = self._bus_recv
            msg = recv(timeout)
            if msg is None:
                return None
        store = self._store
        store(msg, False)
        return msg

    def send_periodic(self, msgs, period: float, *args, **kwargs):
        # frames the bus sends itself (kernel SYNC) come back through recv and are logged there
        return self.bus.send_periodic(msgs, period, *args, **kwargs)

    def shutdown(self) -> None:
        self.bus.shutdown()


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


def stopped_in_bring_up(result: "RunResult") -> bool:
    """The run opened its bus but stopped before its first tick: the loop logs "start" only once
    bring-up (configure, activate) has succeeded."""
    return result.counters.ticks == 0 and not any(kind == "start" for _, kind, _ in result.events)


def default_session_path(scheme: str, directory: Path | str = "sessions") -> Path:
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    return Path(directory) / f"{stamp}_{scheme.replace('+', '-')}.mcap"


def config_attachments(cfg: RigConfig) -> dict[str, tuple[str, bytes]]:
    """The config files a session carries, so that `rig replay --rerun` can rebuild the run: the
    four rig configs, the profile's own file (cia402.yaml), and the files that file names inside
    the config directory (its EDS/DCF files, under their relative paths)."""
    out = {f"configs/{n}": ("application/yaml", cfg.files[n].encode("utf-8")) for n in CONFIG_FILES if n in cfg.files}
    out.update({f"configs/{n}": ("application/yaml", text.encode("utf-8"))
                for n, text in cfg.files.items() if n not in CONFIG_FILES})
    referenced = getattr(load_profile(cfg.hardware), "referenced_files", None)
    if referenced is not None:
        base = cfg.config_dir.resolve()
        for path in referenced(cfg.hardware_config):
            path = Path(path).resolve()
            if path.is_relative_to(base) and path.is_file():
                out[f"configs/{path.relative_to(base).as_posix()}"] = ("text/plain", path.read_bytes())
    return out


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
                 chunk_size: int = CHUNK_SIZE, live: LiveOptions | None = None,
                 event_bytes: int = shm.EVENT_BYTES, force: bool = False, flag: str = "--out",
                 inputs: tuple[Path | str, ...] = ()) -> None:
        if ring_frames < 1 or ring_frames & (ring_frames - 1):
            raise ValueError("ring_frames must be a power of two")
        self.path = Path(path) if path is not None else None
        if self.path is not None:
            # rig.output's rule, checked here (OutputRefused: one line naming ``flag``); the writer
            # process writes a temporary file beside it and renames it when finished
            check_file(self.path, flag, force, inputs)
        #: False after close() if the session logged nothing (the run never reached its bus): no file
        self.kept = self.path is not None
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
                 "publish": {"flag": flag, "force": force},
                 "attachments": config_attachments(cfg)}
        #: the CPU the loop will be pinned to (None: not pinned); the writer process and its live
        #: server then run on the other CPUs, off the loop's
        self.loop_cpu = loop_cpu(c.loop)
        if self.loop_cpu is not None and hasattr(os, "sched_getaffinity"):
            setup["cpus"] = sorted(os.sched_getaffinity(0) - {self.loop_cpu})
        self.tuning = None
        tune_fd: tuple[int, ...] = ()
        if live is not None:
            setup["live"], self.tuning, tune_fd = live_setup(live, cfg)
        self._layout = layout = shm.Layout(ring_frames, int(round(c.loop.duration / c.loop.period)), event_bytes)
        fds = (shm.anonymous_fd("rig-session", layout.block_bytes),
               shm.anonymous_fd("rig-session-ticks", layout.ticks_bytes))
        try:
            block, ticks = shm.map_fd(fds[0], layout.block_bytes), shm.map_fd(fds[1], layout.ticks_bytes)
            setup["poll"] = poll
            setup["shm"] = {"block_fd": fds[0], "ticks_fd": fds[1], "ring_frames": ring_frames,
                            "capacity": layout.capacity, "event_bytes": layout.event_bytes}
            self._proc, self._conn = _start_writer_process((*fds, *tune_fd))
        finally:
            for fd in (*fds, *tune_fd):
                os.close(fd)                    # the child's ends (inherited by now); the mappings stay
        self._init_hot_path(block, ticks, ring_frames, c.loop.clock == "sim")
        self._live_wait = live.wait if live is not None else 0.0
        try:
            self._conn.send((None if self.path is None else str(self.path), setup))
            if not self._conn.poll(_START_TIMEOUT_S):
                raise OSError(f"session writer process did not start in {_START_TIMEOUT_S:g} s")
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
        self._records: TickRecords | None = None
        self.frames_written = self.events_written = self.max_backlog = 0
        self._ticks_written: int | None = None
        self.cpu_s = 0.0
        self.error: str | None = None
        self._result: dict[str, Any] | None = None
        self._closed = False

    def _init_hot_path(self, block: Any, ticks: Any, ring_frames: int, lockstep: bool) -> None:
        """The views the 1 kHz path stores through; the loop thread alone writes the heads, the
        writer process alone the tails (each side keeps its own copy of the other's last value)."""
        lay = self._layout
        self._block, self._tick_block = block, ticks
        view = memoryview(block)
        self._ctr = shm.counters(block)
        self._ctr[shm.ROWS_FINAL] = -1
        self._ring = view[lay.ring_offset:lay.ring_offset + lay.ring_bytes]
        self._ring[::4096] = bytes(len(range(0, len(self._ring), 4096)))   # fault its pages in now, not at 1 kHz
        self._event_ring = view[lay.event_offset:lay.event_offset + lay.event_bytes]
        self._event_ring[::4096] = bytes(len(range(0, len(self._event_ring), 4096)))
        self._columns = lay.columns(ticks)
        self._wait_when_full = lockstep
        self._cap = ring_frames             # 0 once the writer process is gone (nothing is stored then)
        self._frames = FrameRing(self._ring, self._ctr, ring_frames, not lockstep, self._room)
        self._event_head = self._event_tail = self._event_need = 0
        self.events_dropped = 0

    @property
    def ticks_written(self) -> int:
        """Tick rows the writer process has taken (after close(): written to the file)."""
        return self._ticks_written if self._ticks_written is not None else self._ctr[shm.ROWS_TAKEN]

    @property
    def ticks_seen(self) -> int:
        """Ticks the loop has completed so far (what a status line or a benchmark may read)."""
        return self._frames.ticks

    @property
    def dropped(self) -> int:
        """Frames dropped on a full ring (real clock) or after the writer process was lost."""
        return self._frames.dropped

    # -- set-up and end, off the hot path --
    @property
    def live_wait(self) -> float:
        """The --live-wait still to come (s; 0 once waited, or without it)."""
        return self._live_wait

    def wait_for_client(self) -> bool:
        """With ``live.wait``: block until a client subscribes to /live/state (True) or the wait is
        over (False). Not part of the construction, so that the caller waits where a signal may
        interrupt it (Ctrl-C during ``--live-wait`` stops at once; close() still finishes the file)."""
        wait, self._live_wait = self._live_wait, 0.0
        if wait <= 0.0:
            return True
        conn = self._conn
        try:
            if not conn.poll(wait + _START_TIMEOUT_S):
                return False
            kind, subscribed = conn.recv()
        except (OSError, EOFError):
            return False                        # the writer process is gone: close() says so
        return kind == "subscribed" and bool(subscribed)

    def tick_columns(self, capacity: int) -> dict[str, np.ndarray]:
        """The loop's per-tick columns, in the memory the writer process reads (rig/control/recorder.py)."""
        if capacity != self._layout.capacity:
            raise ValueError(f"the loop has {capacity} ticks but the session writer was set up for "
                             f"{self._layout.capacity} (loop.duration / loop.period of its config)")
        return self._columns

    def attach(self, records: TickRecords) -> None:
        """Check that the loop's records are the shared columns (the writer process reads them)."""
        if any(records.columns.get(name) is not col for name, col in self._columns.items()):
            raise ValueError("the loop's tick records are not the session writer's shared columns: pass the "
                             "writer (or a sink that forwards tick_columns()) as the loop's sink")
        self._records = records

    def set_result(self, result: "RunResult") -> None:
        c = result.counters
        self._result = {"reason": result.reason, "exit_code": str(result.exit_code), "ticks": str(c.ticks),
                        "wall_time": repr(result.wall_time), "counters": S.to_json(vars(c))}
        if result.direction_check is not None:       # the bring-up direction check, when it ran
            self._result["direction_check"] = S.to_json(result.direction_check)
        if result.hardware:                          # what the bring-up found (0x6000's code sequence...)
            self._result["bring_up"] = S.to_json(result.hardware)
        if stopped_in_bring_up(result):
            self._result[S.RESULT_STAGE] = S.STAGE_BRING_UP

    def close(self, keep_empty: bool = True) -> None:
        """Drain, write the result, finish the MCAP file. Safe to call twice. ``keep_empty`` False:
        a session that logged nothing (no frame, event or tick: its run never reached the bus) leaves
        no file (``kept`` False after)."""
        if self._closed:
            return
        self._closed = True
        self._ctr[shm.ROWS_FINAL] = self._records.n if self._records is not None else 0
        conn = self._conn
        try:
            conn.send(("close", self._result, {}, keep_empty))
            kind, stats = conn.recv()
            while kind != "done":               # ("subscribed", ...) sent as the rig stopped waiting
                kind, stats = conn.recv()
            self.frames_written = int(stats["frames"])
            self.events_written = int(stats["events"])
            self._ticks_written = int(stats["ticks"])
            self.max_backlog = int(stats["max_backlog"])
            self.cpu_s = float(stats["writer_cpu_s"])
            self.error = stats["writer_error"] or None
            self.kept = stats.get("kept", "1") == "1"
            if "path" in stats:                 # the name was taken while it ran: the session is beside it
                self.path = Path(stats["path"])
        except (OSError, EOFError, ValueError) as exc:   # the writer process died: the run was not logged
            self.error = f"session writer process lost: {exc!r}"
            self._writer_gone()                 # the hot path now only counts what it drops
        finally:
            conn.close()
            self._proc.wait()
            if self.tuning is not None:
                self.tuning.close()

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the hot path: stores into the shared memory, nothing else --
    def tap(self, bus: can.BusABC) -> "WriterTap":
        """The loop's bus with this writer logging every frame (rig.control.sink.tapped uses it)."""
        return WriterTap(bus, self._frames)

    def frame(self, msg: can.Message, tx: bool) -> None:
        self._frames.frame(msg, tx)

    def tick(self, k: int) -> None:
        self._frames.ticks = k + 1
        self._ctr[shm.TICKS] = k + 1

    def event(self, t: float, kind: str, **data: Any) -> None:
        wall = time.time()
        try:
            payload = shm.pack_event_times(wall, t) + _event_json((kind, data)).encode()
        except Exception:                       # e.g. a cycle: the values' text
            payload = shm.pack_event_times(wall, t) + _event_json((kind, {str(key): repr(v)
                                                                          for key, v in data.items()})).encode()
        n = self._event_need = len(payload) + shm.EVENT_PREFIX
        h, ring = self._event_head, self._event_ring
        size = len(ring)
        if h + n - self._event_tail > size and (n > size or not self._room(self._event_fits)):
            self.events_dropped += 1
            self._ctr[shm.EVENTS_DROPPED] = self.events_dropped
            return
        at = h % size
        if at + n <= size:                      # the usual case: no wrap, no concatenation
            shm.pack_event_len(ring, at, len(payload))
            ring[at + shm.EVENT_PREFIX:at + n] = payload
        else:
            shm.put_bytes(ring, h, shm.event_record(payload))
        self._event_head = h + n
        self._ctr[shm.EVENT_HEAD] = h + n

    # -- a full ring (rare: only when the writer process falls behind) --
    def _event_fits(self) -> bool:
        self._event_tail = self._ctr[shm.EVENT_TAIL]
        return bool(self._cap) and self._event_head + self._event_need - self._event_tail <= len(self._event_ring)

    def _room(self, fits: Callable[[], bool]) -> bool:
        """Our copy of the tail says full: read the writer's. Still full: real clock, drop (never
        wait); lockstep, wait for the writer process while it lives."""
        if fits():
            return True
        while self._wait_when_full and self._cap:
            if self._proc.poll() is not None:  # the writer is gone: nothing will make room
                self._writer_gone()
                break
            time.sleep(FULL_WAIT_S)
            if fits():
                return True
        return False

    def _writer_gone(self) -> None:
        """The writer process is lost: from now on frames and events are only counted as dropped."""
        self._cap = self._frames.cap = 0
