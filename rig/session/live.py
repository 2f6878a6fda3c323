"""Live view (and, with --live-tune, online tuning) over the Foxglove WebSocket protocol.

Runs inside the session writer process (writer_proc.py), never in the rig's: it sees the
same batches the MCAP file gets (frames, events, final tick rows), so the 1 kHz loop pays
nothing extra for it but the batches it already hands over, and the server's threads never
touch the loop's interpreter lock. The server is foxglove-sdk's (Rust, its own threads).

Channels (JSON + jsonschema, like the session file):

* ``/live/state`` every tick, not decimated, batched: one message per ``STATE_BATCH`` ticks
  (40 ticks = 25 messages per second at 1 kHz), each field an array over the batch, plus
  ``voltage_limit`` for the clamp lines. Plot it with the x axis on the path ``/live/state.t[:]``.
* ``/live/timing`` timing health, with each ``/live/state`` message: per-cycle rig CPU,
  lateness and SYNC→command latency (µs), the overrun count (the loop's ``overrun`` events)
  and, over the last second, percentiles and histograms.
* ``/can/tx``, ``/can/rx`` every frame at full rate, JSON (python-can Message fields, the
  frame's name from can.yaml); encoded only while a client subscribes.
* ``/events`` the session's events; ``/live/log`` the same as foxglove.Log for the Log panel.

Tuning: the ``parameters`` capability offers rig.control.tuning.PARAMETERS. A set request is checked
here (rig.control.tuning.check_change); an accepted one goes down a pipe to the rig process, whose
loop applies it at the next tick boundary and logs a ``tune`` event; a refused one is also
sent (the loop logs ``tune_refused``), the client gets the unchanged value back and a status
message at level error with the reason (setParameters has no error reply).
The protocol has no authentication: the server binds to 127.0.0.1 unless told otherwise.
"""
from __future__ import annotations

import json
import math
import threading
from collections import deque
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from rig.control.records import TICK_FIELDS
from rig.session import schema as S

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
STATE_BATCH = 40              # ticks per /live/state message: 25 messages/s at 1 kHz
HEALTH_WINDOW = 1000          # ticks in the timing-health window ("the last second" at 1 kHz)
BACKLOG = 1 << 16             # messages queued per client (≈ 13 s of all channels) before the oldest data is dropped
LINGER_S = 2.0                # after the run, keep serving up to this long while clients are subscribed
TOPIC_STATE, TOPIC_TIMING, TOPIC_LOG = "/live/state", "/live/timing", "/live/log"
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")   # the SDK 0.30 speaks protocol v1 as foxglove.sdk.v1
DELAY_EDGES_US = tuple(range(0, 1001, 25))     # lateness and SYNC→command histograms, µs
CPU_EDGES_US = tuple(range(0, 201, 5))         # rig CPU per tick histogram, µs


class LiveError(OSError):
    """The live server could not start (address in use, bad host): one line for the user."""


@dataclass(frozen=True)
class LiveOptions:
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT      # 0: any free port (the bound one is reported back)
    tune: bool = False
    wait: float = 0.0             # s to wait for a client on /live/state before the run starts


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` → (host, port); the host defaults to 127.0.0.1. ValueError names the problem."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"--live {text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"--live {text!r}: port must be 0..65535")
    return host, port


def _array_schema(title: str, fields: dict[str, dict], description: str) -> dict[str, Any]:
    return {"title": title, "description": description, "type": "object", "properties": fields}


# One JSON type per field, no ["number", "null"] unions: the JSON-schema reader of Foxglove-protocol
# viewers (Lichtblick's/Foxglove's mcap-support parseJsonSchema) refuses a whole channel that has one.
# A non-finite value still goes out as null (the descriptions say so); the viewers plot it as a gap.
_NUMS = {"type": "array", "items": {"type": "number"}, "description": "null = no value (NaN/inf)"}
STATE_SCHEMA = _array_schema(
    "rig.TickStateBatch",
    {"k0": {"type": "integer", "description": "tick index of the first entry"},
     "n": {"type": "integer", "description": "ticks in this message"},
     "final": {"type": "boolean", "description": "the run's last message (it may carry no ticks)"},
     "voltage_limit": {"type": "number", "description": "safety.voltage_limit, V (the clamp)"},
     **{name: dict(_NUMS) for name in TICK_FIELDS}},
    "Consecutive ticks of /loop/state (rig/control/records.py TICK_FIELDS), one array per field; null = no value.")
_STATS = {"type": "object", "properties": {q: {"type": "number", "description": "null: no tick in the window"}
                                             for q in ("p50", "p99", "max")}}
TIMING_SCHEMA = _array_schema(
    "rig.TimingHealth",
    {"k0": {"type": "integer"}, "t": dict(_NUMS),
     "cpu_us": dict(_NUMS), "lateness_us": dict(_NUMS), "latency_us": dict(_NUMS),
     "overruns": {"type": "integer", "description": "missed deadlines so far (the loop's overrun events)"},
     "overruns_last_s": {"type": "integer"},
     "window_ticks": {"type": "integer", "description": "ticks in the last-second window"},
     "last_s": {"type": "object", "properties": {n: _STATS for n in ("cpu_us", "lateness_us", "latency_us")}},
     "delay_edges_us": dict(_NUMS), "cpu_edges_us": dict(_NUMS),
     "hist_lateness": dict(_NUMS), "hist_latency": dict(_NUMS), "hist_cpu": dict(_NUMS)},
    "Loop timing per cycle and over the last second (histogram counts per bin; the last bin "
    "also counts everything above it).")


# frames and events as JSON (the live view's own encoding, whatever the session file uses)
FRAME_SCHEMA: dict[str, Any] = {
    "title": "rig.CanFrame", "description": "One CAN frame as it crossed the bus (python-can Message fields).",
    "type": "object",
    "properties": {"timestamp": {"type": "number", "description": "bus timestamp, s"},
                   "id": {"type": "integer", "description": "arbitration id"},
                   "name": {"type": "string", "description": "frame name in configs/can.yaml (null: not in it)"},
                   **{f: {"type": "boolean"} for f in ("extended", "remote", "error", "fd", "brs", "esi")},
                   "dlc": {"type": "integer"}, "data": {"type": "string", "description": "payload bytes, hex"}}}
EVENT_SCHEMA: dict[str, Any] = {
    "title": "rig.Event", "type": "object",
    "properties": {"t": {"type": "number", "description": "session time of the event, s (tick k at k·T)"},
                   "kind": {"type": "string"}, "data": {"type": "object"}}}
_FRAME_JSON = ('{"timestamp":%r,"id":%d,"name":%s,"extended":%s,"remote":%s,"error":%s,'
               '"fd":%s,"brs":%s,"esi":%s,"dlc":%d,"data":"%s"}')
_BOOL = ("false", "true")


def encode_frame(ts: float, cob: int, name: str | None, flags: int, dlc: int, data: bytes) -> bytes:
    return (_FRAME_JSON % (ts, cob, "null" if name is None else json.dumps(name), _BOOL[bool(flags & S.F_EXT)],
                           _BOOL[bool(flags & S.F_RTR)], _BOOL[bool(flags & S.F_ERR)], _BOOL[bool(flags & S.F_FD)],
                           _BOOL[bool(flags & S.F_BRS)], _BOOL[bool(flags & S.F_ESI)], dlc, data.hex())).encode()


def encode_event(t: float, kind: str, data: dict[str, Any]) -> bytes:
    return json.dumps({"t": S.json_safe(float(t)), "kind": kind, "data": S.json_safe(data)}, separators=(",", ":"),
                      ensure_ascii=False).encode()


# foxglove.Log (the Log panel's schema), JSON-encoded like the other channels
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log", "description": "A log message", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                       "nsec": {"type": "integer", "minimum": 0}}},
        "level": {"type": "integer", "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0}}}
LOG_INFO, LOG_WARNING, LOG_ERROR = 2, 3, 4
_LOG_LEVELS = {"overrun": LOG_WARNING, "malformed_frame": LOG_WARNING, "unknown_frame": LOG_WARNING,
               "encoder_missing": LOG_WARNING, "emcy": LOG_ERROR, "stop_failed": LOG_ERROR,
               "can_error": LOG_ERROR, "tune_refused": LOG_ERROR}


def _json_list(values: list[float]) -> str:
    return "[" + ",".join("null" if v != v or v in (math.inf, -math.inf) else repr(v) for v in values) + "]"


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if not len(x):
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(x, (50, 99))
    return {"p50": round(float(p50), 2), "p99": round(float(p99), 2), "max": round(float(x.max()), 2)}


def _hist(x: np.ndarray, edges: tuple[int, ...]) -> list[int]:
    x = x[np.isfinite(x)]
    return np.histogram(np.clip(x, edges[0], edges[-1]), bins=edges)[0].tolist()


def _listener(live: "LiveServer") -> Any:
    """foxglove-sdk's ServerListener (its defaults for the rest): subscriptions and parameters,
    called on the SDK's threads."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            if channel.topic == TOPIC_STATE:
                live.subscriber(+1)

        def on_unsubscribe(self, client: Any, channel: Any) -> None:   # also on a disconnect
            if channel.topic == TOPIC_STATE:
                live.subscriber(-1)

        def on_get_parameters(self, client: Any, param_names: list[str], request_id: str | None = None) -> list:
            return live.parameters(param_names)

        def on_set_parameters(self, client: Any, parameters: list, request_id: str | None = None) -> list:
            return live.set_parameters(parameters)

    return Listener()


class LiveServer:
    """The WebSocket server and its channels, fed one writer batch at a time."""

    def __init__(self, setup: dict[str, Any], opts: LiveOptions, tune_conn: Connection | None) -> None:
        import foxglove
        from foxglove.websocket import Capability
        self.real = setup["clock"] == "real"
        self.start_ns, self.period_ns = setup["start_ns"], setup["period_ns"]
        self.sync_id = setup["sync_id"]
        self.name_of = setup["names"].get
        self.voltage_limit = float(setup["live"]["voltage_limit"])
        self.subscribed = threading.Event()      # a client has subscribed to /live/state (--live-wait)
        self._subscribers = 0
        self._gone = threading.Condition()
        self.ctx = foxglove.Context()
        ch = foxglove.Channel
        self.ch_state = ch(TOPIC_STATE, schema=STATE_SCHEMA, message_encoding="json", context=self.ctx)
        self.ch_timing = ch(TOPIC_TIMING, schema=TIMING_SCHEMA, message_encoding="json", context=self.ctx)
        frame_schema = foxglove.Schema(name="rig.CanFrame", encoding="jsonschema",
                                       data=json.dumps(FRAME_SCHEMA).encode())
        event_schema = foxglove.Schema(name="rig.Event", encoding="jsonschema", data=json.dumps(EVENT_SCHEMA).encode())
        self.ch_tx = ch(S.TOPIC_TX, schema=frame_schema, message_encoding="json", context=self.ctx)
        self.ch_rx = ch(S.TOPIC_RX, schema=frame_schema, message_encoding="json", context=self.ctx)
        self.ch_event = ch(S.TOPIC_EVENT, schema=event_schema, message_encoding="json", context=self.ctx)
        log_schema = foxglove.Schema(name="foxglove.Log", encoding="jsonschema",
                                     data=json.dumps(LOG_SCHEMA).encode())
        self.ch_log = ch(TOPIC_LOG, schema=log_schema, message_encoding="json", context=self.ctx)
        # tuning: the writer's view of the config, including changes sent but not yet applied
        self._tune_conn = tune_conn
        self._lock = threading.Lock()
        if opts.tune:
            t = setup["live"]["tuning"]
            from rig.drivers.profiles.rig_nodes.protocol import CanLayout
            self._control, self._plant = t["control"], t["plant"]
            self._layout = CanLayout(spec=t["layout_spec"], source="can.yaml")
            self._resolution = t["resolution"]          # the profile's encoder, as the start-up check used
        caps = [Capability.Parameters] if opts.tune else []
        self.server = foxglove.start_server(
            name=f"rig {setup['live'].get('scheme', '')}".strip(), host=opts.host, port=opts.port,
            capabilities=caps, server_listener=_listener(self), context=self.ctx,
            message_backlog_size=BACKLOG)
        self.port = self.server.port
        # tick rows not yet sent (fewer than STATE_BATCH), per-tick SYNC times, health window
        self._pending: dict[str, list] = {name: [] for name in TICK_FIELDS}
        self._k0 = 0
        self._sync_ns: dict[int, int] = {}
        self._window = {n: deque(maxlen=HEALTH_WINDOW) for n in ("cpu", "lateness", "latency")}
        self._overrun_ticks: deque[int] = deque()
        self.overruns = 0
        self.error: str | None = None

    def subscriber(self, step: int) -> None:
        with self._gone:
            self._subscribers += step
            self._gone.notify_all()
        if step > 0:
            self.subscribed.set()

    # -- parameters (SDK threads) --
    def _param(self, name: str, value: Any) -> Any:
        from foxglove.websocket import Parameter, ParameterType
        if isinstance(value, bool):
            return Parameter(name, value=value)
        if isinstance(value, tuple):
            return Parameter(name, value=[float(v) for v in value], type=ParameterType.Float64Array)
        return Parameter(name, value=float(value), type=ParameterType.Float64)

    def parameters(self, names: list[str] | None = None) -> list:
        from rig.control.tuning import current_values
        if self._tune_conn is None:
            return []
        with self._lock:
            values = current_values(self._control)
        return [self._param(n, v) for n, v in values.items() if not names or n in names]

    def set_parameters(self, parameters: list) -> list:
        from foxglove import StatusLevel
        from rig.control.tuning import ParamChange, TuningError, check_change, current_values
        if self._tune_conn is None:
            return []
        out = []
        with self._lock:
            for p in parameters:
                value = p.get_value()
                try:
                    self._control, value = check_change(self._control, self._plant, self._layout, p.name, value,
                                                                      resolution=self._resolution)
                    change = ParamChange(p.name, value)
                except TuningError as exc:
                    change = ParamChange(p.name, value if _plainable(value) else repr(value), ok=False,
                                         reason=str(exc))
                    self.server.publish_status(f"refused: {exc}", StatusLevel.Error, id=f"tune-{p.name}")
                try:
                    self._tune_conn.send(change)
                except (OSError, ValueError):
                    self.server.publish_status("the run has ended: nothing to tune", StatusLevel.Error)
                current = current_values(self._control)
                if p.name in current:
                    out.append(self._param(p.name, current[p.name]))
        return out

    # -- data (the writer's main thread) --
    def batch(self, frames: bytes, events: list[tuple], first: int, columns: dict[str, bytes] | None) -> None:
        """One writer batch. A failure here ends the live view, never the session file."""
        if self.error is not None:
            return
        try:
            if frames:
                self._frames(frames)
            if events:
                self._events(events)
            if columns is not None:
                self._ticks(first, columns)
        except Exception as exc:
            from foxglove import StatusLevel
            self.error = f"{type(exc).__name__}: {exc}"
            self.server.publish_status(f"live view stopped: {self.error}", StatusLevel.Error)

    def _frames(self, records: bytes) -> None:
        tx_on, rx_on = self.ch_tx.has_sinks(), self.ch_rx.has_sinks()
        sync_id, real, start, period = self.sync_id, self.real, self.start_ns, self.period_ns
        log_tx, log_rx, name_of = self.ch_tx.log, self.ch_rx.log, self.name_of
        for wall, ts, cob, flags, dlc, n, k, data in S.FRAME_RECORD.iter_unpack(records):
            tx, ext = bool(flags & S.F_TX), bool(flags & S.F_EXT)
            log = round(wall * 1e9) if real else start + k * period
            if tx and cob == sync_id and not ext and real:
                self._sync_ns[k] = log
            if (tx and tx_on) or (not tx and rx_on):
                payload = encode_frame(ts, cob, None if ext else name_of(cob), flags, dlc, data[:n])
                (log_tx if tx else log_rx)(payload, log_time=log)

    def _events(self, events: list[tuple]) -> None:
        from foxglove import StatusLevel
        for wall, t, kind, data in events:
            log = round(wall * 1e9) if self.real else self.start_ns + round(t * 1e9)
            self.ch_event.log(encode_event(t, kind, data), log_time=log)
            if kind == "overrun":
                self.overruns += 1
                self._overrun_ticks.append(int(data.get("tick", 0)))
            text = f"t={t:.3f} s {kind} " + json.dumps(S.json_safe(data), separators=(",", ":"), ensure_ascii=False)
            self.ch_log.log(json.dumps({"timestamp": {"sec": log // 10**9, "nsec": log % 10**9},
                                        "level": _LOG_LEVELS.get(kind, LOG_INFO), "message": text,
                                        "name": "rig", "file": "", "line": 0}).encode(), log_time=log)
            if kind == "tune":
                self.server.publish_status(f"applied at tick {data.get('tick')}: {data.get('name')} "
                                           f"{data.get('old')} → {data.get('new')}", StatusLevel.Info,
                                           id=f"tune-{data.get('name')}")

    def _ticks(self, first: int, raw: dict[str, bytes]) -> None:
        cols = {name: np.frombuffer(raw[name], dtype=dtype).tolist() for name, dtype in TICK_FIELDS.items()}
        pending = self._pending
        if not pending["t"]:
            self._k0 = first
        for name in TICK_FIELDS:
            pending[name].extend(cols[name])
        while len(pending["t"]) >= STATE_BATCH:
            self._emit(STATE_BATCH)

    def flush(self) -> None:
        """Send the last batch (end of the run), marked final even when it carries no ticks."""
        self._emit(len(self._pending["t"]), final=True)

    def _emit(self, n: int, final: bool = False) -> None:
        pending, k0 = self._pending, self._k0
        part = {name: pending[name][:n] for name in TICK_FIELDS}
        for name in TICK_FIELDS:
            del pending[name][:n]
        self._k0 = k0 + n
        log = None
        if self.real:
            log = self._sync_ns.get(k0)
            for k in range(k0, k0 + n):
                self._sync_ns.pop(k, None)
        if log is None:
            log = self.start_ns + k0 * self.period_ns
        if self.ch_state.has_sinks():          # nobody subscribed: nothing to encode
            body = ",".join(f'"{name}":' + (_json_list(v) if TICK_FIELDS[name] == "f8" else json.dumps(v))
                            for name, v in part.items())
            self.ch_state.log(f'{{"k0":{k0},"n":{n},"final":{_BOOL[final]},"voltage_limit":{self.voltage_limit!r},'
                              f'{body}}}'.encode(), log_time=log)
        if n:
            self._health(k0, n, part, log)

    def _health(self, k0: int, n: int, part: dict[str, list], log: int) -> None:
        us = {name: [v * 1e6 for v in part[name]] for name in ("cpu", "lateness", "latency")}
        w = self._window
        for name in w:
            w[name].extend(us[name])
        k_last = k0 + n - 1
        while self._overrun_ticks and self._overrun_ticks[0] <= k_last - HEALTH_WINDOW:
            self._overrun_ticks.popleft()
        if not self.ch_timing.has_sinks():
            return
        arrays = {name: np.fromiter(w[name], dtype=float, count=len(w[name])) for name in w}
        msg = {"k0": k0, "t": part["t"], "cpu_us": us["cpu"], "lateness_us": us["lateness"],
               "latency_us": us["latency"], "overruns": self.overruns, "overruns_last_s": len(self._overrun_ticks),
               "window_ticks": len(arrays["cpu"]),
               "last_s": {f"{name}_us": _stats(a) for name, a in arrays.items()},
               "delay_edges_us": list(DELAY_EDGES_US[:-1]), "cpu_edges_us": list(CPU_EDGES_US[:-1]),
               "hist_lateness": _hist(arrays["lateness"], DELAY_EDGES_US),
               "hist_latency": _hist(arrays["latency"], DELAY_EDGES_US),
               "hist_cpu": _hist(arrays["cpu"], CPU_EDGES_US)}
        self.ch_timing.log(json.dumps(S.json_safe(msg), separators=(",", ":")).encode(), log_time=log)

    def close(self) -> None:
        """Send the final batch, give subscribed clients up to LINGER_S to take what is queued for
        them (a client that has read the final message can simply leave), then stop."""
        if self.error is None:
            self.flush()
            with self._gone:
                self._gone.wait_for(lambda: self._subscribers <= 0, LINGER_S)
        if self._tune_conn is not None:
            try:
                self._tune_conn.close()
            except OSError:
                pass
        self.server.stop()


def _plainable(value: Any) -> bool:
    return value is None or isinstance(value, (bool, int, float, str, list, tuple))


def live_setup(opts: LiveOptions, cfg: Any) -> tuple[dict[str, Any], Any, tuple[int, ...]]:
    """(rig process) What the writer process needs to serve ``cfg``'s session: the setup entry,
    the loop's TuningInbox (None without tuning) and the fd the child inherits for it."""
    import dataclasses
    import socket
    entry: dict[str, Any] = {"options": dataclasses.asdict(opts), "scheme": cfg.control.sensing.scheme,
                             "voltage_limit": cfg.control.safety.voltage_limit, "tune_fd": None}
    if not opts.tune:
        return entry, None, ()
    from multiprocessing.connection import Connection as _Conn

    from rig.control.tuning import TuningInbox
    ours, theirs = socket.socketpair()
    fd = theirs.detach()
    entry["tune_fd"] = fd
    entry["tuning"] = {"control": cfg.control, "plant": cfg.plant, "layout_spec": cfg.layout.spec,
                       "resolution": cfg.rad_per_count}
    return entry, TuningInbox(_Conn(ours.detach())), (fd,)


def start(setup: dict[str, Any]) -> LiveServer | None:
    """The live server a session's setup asks for (None without --live). (``--live-wait`` is
    waited out after the writer process has reported ready: writer_proc._await_subscriber.)"""
    live = setup.get("live")
    if not live:
        return None
    opts = LiveOptions(**live["options"])
    tune_conn = Connection(live["tune_fd"]) if live.get("tune_fd") is not None else None
    try:
        server = LiveServer(setup, opts, tune_conn)
    except Exception as exc:
        raise LiveError(f"--live {opts.host}:{opts.port}: cannot serve ({exc})") from None
    return server


class NoFile:
    """Stands in for the session file when the run is live only (--live with --no-log)."""

    frames = events = ticks = 0

    def flush(self) -> None:
        pass

    def frames_from(self, records: bytes) -> None:
        pass

    def events_from(self, events: list[tuple]) -> None:
        pass

    def tick_rows(self, first: int, raw: dict[str, bytes]) -> None:
        pass

    def finish(self, result: dict[str, str], keep_empty: bool = True) -> None:
        pass
