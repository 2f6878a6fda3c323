"""The session file format: MCAP topics, their JSON schemas and the JSON encoders/decoders.

JSON with jsonschema (MCAP's well-known encoding) so any MCAP reader can decode it and
Foxglove's Plot panel plots fields such as ``/loop/state.error`` directly. The encoders
build each message from a fixed template (no dict per message), which keeps the writer
thread's share of the interpreter small; floats are written with ``repr`` so they read
back bit-for-bit, and NaN ("no value") becomes JSON ``null``.
"""
from __future__ import annotations

import json
import math
import struct
from typing import Any

from ..records import TICK_FIELDS

FORMAT = "rig-session"
FORMAT_VERSION = "1"
PROFILE = ""                 # no ROS profile: plain JSON channels

TOPIC_TX = "/can/tx"         # frames the rig sent
TOPIC_RX = "/can/rx"         # frames the rig received
TOPIC_TICK = "/loop/state"   # one message per control tick
TOPIC_EVENT = "/events"      # start, stop, faults, limits, lost samples
FRAME_TOPICS = (TOPIC_TX, TOPIC_RX)

# MCAP metadata record names
META_SESSION = "session"     # scheme, clock, host, versions, start time, overrides (flags; "set": --set paths)
META_CONFIG = "config"       # the fully resolved configuration (JSON)
META_RESULT = "result"       # written at the end: reason, exit code, counters, writer statistics

# A frame as the hot path stores it (SessionWriter's ring buffer, then the pipe to the writer
# process): rig wall time, bus timestamp, id, flags (bit 0 extended, 1 remote, 2 error, 3 FD,
# 4 bitrate switch, 5 error state indicator, 6 sent by the rig), dlc, data length, tick, data.
FRAME_RECORD = struct.Struct("<ddIBBBI64s")
F_EXT, F_RTR, F_ERR, F_FD, F_BRS, F_ESI, F_TX = (1 << i for i in range(7))

FRAME_FIELDS = ("timestamp", "id", "name", "extended", "remote", "error", "fd", "brs", "esi", "dlc", "data")
TICK_KEYS = ("k",) + tuple(TICK_FIELDS)

FRAME_SCHEMA: dict[str, Any] = {
    "title": "rig.CanFrame",
    "description": "One CAN frame as it crossed the bus (python-can Message fields).",
    "type": "object",
    "properties": {
        "timestamp": {"type": "number", "description": "bus timestamp, s (python-can Message.timestamp)"},
        "id": {"type": "integer", "description": "arbitration id"},
        "name": {"type": ["string", "null"], "description": "frame name in configs/can.yaml (null: unknown)"},
        "extended": {"type": "boolean"},
        "remote": {"type": "boolean"},
        "error": {"type": "boolean"},
        "fd": {"type": "boolean"},
        "brs": {"type": "boolean"},
        "esi": {"type": "boolean"},
        "dlc": {"type": "integer"},
        "data": {"type": "string", "description": "payload bytes, hex"},
    },
    "required": list(FRAME_FIELDS),
}

_TICK_TYPES = {"f8": {"type": ["number", "null"]}, "u1": {"type": "integer"}}
TICK_SCHEMA: dict[str, Any] = {
    "title": "rig.TickState",
    "description": "The control loop's state at one 1 kHz tick (rig/records.py TICK_FIELDS); "
                   "null = no value (e.g. no encoder sample).",
    "type": "object",
    "properties": {"k": {"type": "integer", "description": "tick index"},
                   **{name: dict(_TICK_TYPES[dt]) for name, dt in TICK_FIELDS.items()}},
    "required": list(TICK_KEYS),
}

EVENT_SCHEMA: dict[str, Any] = {
    "title": "rig.Event",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "session time of the event, s (tick k at k·T)"},
        "kind": {"type": "string", "description": "start, stop, emcy, encoder_missing, stop_failed, ..."},
        "data": {"type": "object"},
    },
    "required": ["t", "kind", "data"],
}

SCHEMAS = {"rig.CanFrame": FRAME_SCHEMA, "rig.TickState": TICK_SCHEMA, "rig.Event": EVENT_SCHEMA}
TOPIC_SCHEMAS = {TOPIC_TX: "rig.CanFrame", TOPIC_RX: "rig.CanFrame", TOPIC_TICK: "rig.TickState",
                 TOPIC_EVENT: "rig.Event"}


def schema_bytes(name: str) -> bytes:
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()


def _num(x: float) -> str:
    return repr(x) if math.isfinite(x) else "null"


_FRAME_TEMPLATE = ('{"timestamp":%s,"id":%d,"name":%s,"extended":%s,"remote":%s,"error":%s,'
                   '"fd":%s,"brs":%s,"esi":%s,"dlc":%d,"data":"%s"}')
_BOOL = ("false", "true")


def encode_frame(timestamp: float, arbitration_id: int, name: str | None, extended: bool, remote: bool,
                 error: bool, fd: bool, brs: bool, esi: bool, dlc: int, data: bytes) -> bytes:
    return (_FRAME_TEMPLATE % (_num(timestamp), arbitration_id, "null" if name is None else json.dumps(name),
                               _BOOL[extended], _BOOL[remote], _BOOL[error], _BOOL[fd], _BOOL[brs],
                               _BOOL[esi], dlc, data.hex())).encode()


def decode_frame(payload: bytes) -> dict[str, Any]:
    d = json.loads(payload)
    d["data"] = bytes.fromhex(d["data"])
    return d


_TICK_TEMPLATE = "{" + ",".join(f'"{k}":%s' for k in TICK_KEYS) + "}"


def encode_ticks(columns: dict[str, Any], start: int, stop: int, first_k: int | None = None) -> list[bytes]:
    """JSON messages for rows start..stop-1 of the columns (numpy arrays); k = row + first_k − start
    (by default k = row)."""
    cols = []
    for name, dtype in TICK_FIELDS.items():
        values = columns[name][start:stop].tolist()
        if dtype == "f8":
            cols.append(["null" if v != v or v in (math.inf, -math.inf) else repr(v) for v in values])
        else:
            cols.append([str(int(v)) for v in values])
    k0 = start if first_k is None else first_k
    ks = [str(k) for k in range(k0, k0 + (stop - start))]
    template = _TICK_TEMPLATE
    return [(template % row).encode() for row in zip(ks, *cols)]


def decode_tick(payload: bytes) -> dict[str, Any]:
    return json.loads(payload)


def _plain(value: Any) -> Any:
    """JSON-safe copy of event data: NaN/inf → null, unknown objects → str."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item"):          # numpy scalars
        return _plain(value.item())
    return str(value)


def encode_event(t: float, kind: str, data: dict[str, Any]) -> bytes:
    return json.dumps({"t": _plain(float(t)), "kind": kind, "data": _plain(data)},
                      separators=(",", ":"), allow_nan=False).encode()


def to_json(value: Any) -> str:
    """Metadata values are strings: structured ones are stored as JSON text."""
    return json.dumps(_plain(value), separators=(",", ":"), allow_nan=False, sort_keys=True)
