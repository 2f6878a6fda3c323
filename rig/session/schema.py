"""The session file format: MCAP topics, their ros2msg schemas (CDR) and the legacy JSON ones.

Format 2 (written now): every channel is ROS 2 CDR with its ``ros2msg`` schema text in the
file, an encoding Foxglove and ``mcap-ros2-support`` decode by themselves. A frame is one
message in the shape of ROS ``can_msgs/Frame`` (id, flags, dlc, data; plus the bus
timestamp and the payload length); the id → frame-name table is in the ``session`` (or
``can_log``) metadata. A tick is one message of fixed layout, so Foxglove's Plot panel
plots ``/loop/state.error`` directly. Fixed layouts give fixed-size MCAP message records,
which the reader decodes with one numpy view per chunk instead of a loop per message.

Format 1 (JSON with jsonschema) is still read: the files already on disk.
"""
from __future__ import annotations

import json
import math
import re
import struct
from typing import Any

import numpy as np

from rig.control.records import TICK_FIELDS

FORMAT = "rig-session"
FORMAT_VERSION = "2"
READ_VERSIONS = ("1", "2")
PROFILE = "ros2"             # CDR with ros2msg schemas (MCAP's well-known ROS 2 profile)

TOPIC_TX = "/can/tx"         # frames the rig sent
TOPIC_RX = "/can/rx"         # frames the rig received
TOPIC_FD_TX = "/can/fd/tx"   # CAN FD frames (payload > 8 bytes); the rig itself sends none
TOPIC_FD_RX = "/can/fd/rx"
TOPIC_TICK = "/loop/state"   # one message per control tick
TOPIC_EVENT = "/events"      # start, stop, faults, limits, lost samples
FRAME_TOPICS = (TOPIC_TX, TOPIC_RX, TOPIC_FD_TX, TOPIC_FD_RX)
TX_TOPICS = (TOPIC_TX, TOPIC_FD_TX)

# MCAP metadata record names
META_SESSION = "session"     # scheme, clock, host, versions, start time, overrides (flags; "set": --set paths), frame names
META_CONFIG = "config"       # the fully resolved configuration (JSON)
META_RESULT = "result"       # written at the end: reason, exit code, counters, writer statistics
META_CAN_LOG = "can_log"     # a python-can Logger's file (rig.session.canio.McapWriter)
# the result record's "stage": where a run stopped, when not in its control loop
RESULT_STAGE = "stage"
STAGE_BRING_UP = "bring-up"   # the bus opened, but the devices were never brought up (no tick ran)

# A frame as the hot path stores it (SessionWriter's ring buffer, then the pipe to the writer
# process): rig wall time, bus timestamp, id, flags (bit 0 extended, 1 remote, 2 error, 3 FD,
# 4 bitrate switch, 5 error state indicator, 6 sent by the rig), dlc, data length, tick, data.
FRAME_RECORD = struct.Struct("<ddIBBBI64s")
F_EXT, F_RTR, F_ERR, F_FD, F_BRS, F_ESI, F_TX = (1 << i for i in range(7))
RING_DTYPE = np.dtype([("wall", "<f8"), ("ts", "<f8"), ("id", "<u4"), ("flags", "u1"), ("dlc", "u1"),
                       ("n", "u1"), ("k", "<u4"), ("data", "u1", 64)])
assert RING_DTYPE.itemsize == FRAME_RECORD.size

# -- format 2: ros2msg schemas --

FRAME_NAME = "rig_msgs/msg/CanFrame"
FD_FRAME_NAME = "rig_msgs/msg/CanFdFrame"
TICK_NAME = "rig_msgs/msg/TickState"
EVENT_NAME = "rig_msgs/msg/Event"

_FRAME_HEAD = """\
# One CAN frame as it crossed the bus, in the shape of ROS can_msgs/Frame (id, flags, dlc, data).
# The frame's name (configs/can.yaml) is in the file's metadata: "frame_names", id -> name.
float64 timestamp  # bus timestamp, s (python-can Message.timestamp)
uint32 id  # arbitration id
bool is_rtr
bool is_extended
bool is_error
bool is_fd
bool bitrate_switch
bool error_state_indicator
uint8 dlc  # python-can Message.dlc
uint8 len  # payload bytes in data (the rest is zero)
"""
FRAME_MSG = _FRAME_HEAD + "uint8[8] data\n"
FD_FRAME_MSG = _FRAME_HEAD + "uint8[64] data\n"

_TICK_DOC = {
    "t": "scheduled tick time k*T, s", "theta_d": "reference, rad", "theta_raw": "encoder angle (NaN: none), rad",
    "theta_true": "simulator's true angle (NaN on hardware), rad", "sensed": "sensing stage output, rad",
    "velocity": "velocity estimate, rad/s", "error": "theta_d - theta_raw, rad", "v_d": "feed-forward, V",
    "v_a": "commanded voltage, V", "v_applied": "voltage the amplifier reports, V",
    "lateness": "tick start - ideal start, s (to 2^-30 s)", "latency": "SYNC sent -> command sent, s (to 2^-30 s)",
    "cpu": "rig code time this tick, s (to 2^-30 s)", "missed": "1: no encoder sample at this tick"}
_ROS_TYPE = {"f8": "float64", "u1": "uint8", "u4": "uint32"}

# Wall-clock measurements of a tick (perf_counter differences): stored rounded to a multiple of
# TIMING_QUANTUM_S = 2^-30 s (0.93 ns). A clock read costs tens of ns, so the digits below 1 ns
# are noise; as float64 seconds they filled every mantissa byte (~1 B/tick each after zstd). A
# multiple of 2^-30 s below 4 s has at most 32 significant bits: the low mantissa bytes are zero.
# Scaling by a power of two is exact, so the value stays in seconds and no reader changes.
TIMING_FIELDS = ("lateness", "latency", "cpu")
TIMING_QUANTUM_S = 2.0 ** -30


def quantise_timing(x: np.ndarray) -> np.ndarray:
    """``x`` (s) rounded to the nearest multiple of TIMING_QUANTUM_S (NaN stays NaN; |error| <= 0.47 ns)."""
    return np.round(np.asarray(x, np.float64) * 2.0 ** 30) * TIMING_QUANTUM_S


def _tick_msg() -> str:
    lines = ["# The control loop's state at one tick (rig/control/records.py TICK_FIELDS); NaN = no value.",
             "uint32 k  # tick index"]
    ints = [n for n, d in TICK_FIELDS.items() if d != "f8"]
    floats = [n for n, d in TICK_FIELDS.items() if d == "f8"]
    for name in ints + floats:            # the small ones first: no padding between the float64s
        lines.append(f"{_ROS_TYPE[TICK_FIELDS[name]]} {name}  # {_TICK_DOC.get(name, '')}".rstrip(" #"))
    return "\n".join(lines) + "\n"


TICK_MSG = _tick_msg()
EVENT_MSG = """\
# A loop event: start, stop, emcy, encoder_missing, ...
float64 t  # session time of the event, s (tick k at k*T)
string kind
string data  # the event's fields as JSON
"""
SCHEMAS = {FRAME_NAME: FRAME_MSG, FD_FRAME_NAME: FD_FRAME_MSG, TICK_NAME: TICK_MSG, EVENT_NAME: EVENT_MSG}
TOPIC_SCHEMAS = {TOPIC_TX: FRAME_NAME, TOPIC_RX: FRAME_NAME, TOPIC_FD_TX: FD_FRAME_NAME,
                 TOPIC_FD_RX: FD_FRAME_NAME, TOPIC_TICK: TICK_NAME, TOPIC_EVENT: EVENT_NAME}
SCHEMA_ENCODING, MESSAGE_ENCODING = "ros2msg", "cdr"

CDR_HEADER = b"\x00\x01\x00\x00"       # CDR, little endian
_PRIMITIVE = {"bool": "u1", "uint8": "u1", "int8": "i1", "byte": "u1", "char": "u1", "uint16": "<u2",
              "int16": "<i2", "uint32": "<u4", "int32": "<i4", "uint64": "<u8", "int64": "<i8",
              "float32": "<f4", "float64": "<f8"}
_FIELD = re.compile(r"^\s*([a-z0-9_]+)(?:\[(\d+)\])?\s+([A-Za-z][A-Za-z0-9_]*)\s*(?:#.*)?$")


def cdr_dtype(msg: str) -> np.dtype | None:
    """The numpy dtype of a CDR message (after its 4-byte header) for a flat ros2msg of
    primitives and fixed arrays, with CDR's alignment; None for anything else (strings, ...)."""
    names, formats, offsets, off = [], [], [], 0
    for line in msg.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = _FIELD.match(line)
        if m is None or m.group(1) not in _PRIMITIVE:
            return None
        base = np.dtype(_PRIMITIVE[m.group(1)])
        off = -(-off // base.itemsize) * base.itemsize
        count = int(m.group(2)) if m.group(2) else None
        names.append(m.group(3))
        formats.append((base, count) if count is not None else base)
        offsets.append(off)
        off += base.itemsize * (count or 1)
    if not names:
        return None
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": off})


# An MCAP message record: opcode, record length, then the Message fields and the payload
_RECORD_HEAD = [("op", "u1"), ("length", "<u8"), ("channel", "<u2"), ("seq", "<u4"), ("log", "<u8"),
                ("pub", "<u8"), ("cdr", "<u4")]
RECORD_HEAD_SIZE = 1 + 8 + 2 + 4 + 8 + 8      # 31: before the payload


def record_dtype(payload: np.dtype) -> np.dtype:
    """A whole MCAP message record (head, CDR header, fixed payload) as one numpy dtype."""
    names = [n for n, _ in _RECORD_HEAD] + ["msg"]
    formats = [f for _, f in _RECORD_HEAD] + [payload]
    offsets = [0, 1, 9, 11, 15, 23, 31, 35]
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": 35 + payload.itemsize})


FRAME_DTYPE = cdr_dtype(FRAME_MSG)
FD_FRAME_DTYPE = cdr_dtype(FD_FRAME_MSG)
TICK_DTYPE = cdr_dtype(TICK_MSG)
FRAME_REC = record_dtype(FRAME_DTYPE)
FD_FRAME_REC = record_dtype(FD_FRAME_DTYPE)
TICK_REC = record_dtype(TICK_DTYPE)
CDR_MAGIC = int.from_bytes(CDR_HEADER, "little")


def frame_records(ring: np.ndarray, channels: tuple[int, int], seq0: tuple[int, int], log: np.ndarray,
                  fd: bool = False) -> tuple[bytes, tuple[int, int]]:
    """MCAP message records for ring rows (RING_DTYPE) of one payload size class.

    channels/seq0: (tx, rx) channel ids and the sequence numbers used so far; returns the
    records and the new sequence numbers. ``log`` holds the log times (ns)."""
    n = len(ring)
    rec = np.zeros(n, FD_FRAME_REC if fd else FRAME_REC)
    flags = ring["flags"]
    tx = (flags & F_TX).astype(bool)
    rec["op"] = 0x05
    rec["length"] = rec.itemsize - 9
    rec["channel"] = np.where(tx, channels[0], channels[1])
    ntx = np.cumsum(tx)
    nrx = np.arange(1, n + 1) - ntx
    rec["seq"] = np.where(tx, seq0[0] + ntx, seq0[1] + nrx)
    rec["log"] = log
    rec["pub"] = log
    rec["cdr"] = CDR_MAGIC
    m = rec["msg"]
    m["timestamp"] = ring["ts"]
    m["id"] = ring["id"]
    m["is_extended"] = flags & F_EXT
    m["is_rtr"] = (flags & F_RTR) >> 1
    m["is_error"] = (flags & F_ERR) >> 2
    m["is_fd"] = (flags & F_FD) >> 3
    m["bitrate_switch"] = (flags & F_BRS) >> 4
    m["error_state_indicator"] = (flags & F_ESI) >> 5
    m["dlc"] = ring["dlc"]
    m["len"] = ring["n"]
    width = 64 if fd else 8
    data = ring["data"][:, :width].copy()
    data[np.arange(width)[None, :] >= ring["n"][:, None]] = 0      # beyond len: zero (the ring row is reused)
    m["data"] = data
    return rec.tobytes(), (int(seq0[0] + (ntx[-1] if n else 0)), int(seq0[1] + (nrx[-1] if n else 0)))


def tick_records(columns: dict[str, np.ndarray], first_k: int, channel: int, log: np.ndarray) -> bytes:
    n = len(log)
    rec = np.zeros(n, TICK_REC)
    rec["op"] = 0x05
    rec["length"] = rec.itemsize - 9
    rec["channel"] = channel
    ks = np.arange(first_k, first_k + n)
    rec["seq"] = ks + 1
    rec["log"] = log
    rec["pub"] = log
    rec["cdr"] = CDR_MAGIC
    m = rec["msg"]
    m["k"] = ks
    for name in TICK_FIELDS:
        m[name] = columns[name]
    return rec.tobytes()


def _cdr_string(out: bytearray, text: str) -> None:
    raw = text.encode() + b"\x00"
    out += b"\x00" * (-len(out) % 4)
    out += struct.pack("<I", len(raw)) + raw


def encode_event(t: float, kind: str, data: dict[str, Any]) -> bytes:
    body = bytearray(struct.pack("<d", float(t)))
    _cdr_string(body, kind)
    _cdr_string(body, json.dumps(json_safe(data), separators=(",", ":"), allow_nan=False))
    return CDR_HEADER + bytes(body)


def _read_cdr_string(body: bytes, off: int) -> tuple[str, int]:
    off += -off % 4
    (n,) = struct.unpack_from("<I", body, off)
    if n == 0 or off + 4 + n > len(body) or body[off + 3 + n] != 0:
        raise ValueError("bad CDR string")
    return body[off + 4:off + 3 + n].decode(), off + 4 + n


def decode_event(payload: bytes) -> dict[str, Any]:
    if payload[:4] != CDR_HEADER:
        raise ValueError("not little-endian CDR")
    body = payload[4:]
    (t,) = struct.unpack_from("<d", body, 0)
    kind, off = _read_cdr_string(body, 8)
    data, _ = _read_cdr_string(body, off)
    d = json.loads(data)
    if not isinstance(d, dict):
        raise ValueError("event data is not an object")
    return {"t": t, "kind": kind, "data": d}


# -- format 1 (JSON), read only: the sessions recorded before format 2 --

JSON_FRAME, JSON_TICK, JSON_EVENT = "rig.CanFrame", "rig.TickState", "rig.Event"
TICK_KEYS = ("k",) + tuple(TICK_FIELDS)


def decode_json_frame(payload: bytes) -> dict[str, Any]:
    d = json.loads(payload)
    d["data"] = bytes.fromhex(d["data"])
    return d


def decode_json_event(payload: bytes) -> dict[str, Any]:
    d = json.loads(payload)
    if not isinstance(d, dict) or not isinstance(d.get("kind"), str):
        raise ValueError("not an event object")
    return d


def json_safe(value: Any) -> Any:
    """JSON-safe copy of event data: NaN/inf → null, unknown objects → str."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (bool, int, str)) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item"):          # numpy scalars
        return json_safe(value.item())
    return str(value)


def to_json(value: Any) -> str:
    """Metadata values are strings: structured ones are stored as JSON text."""
    return json.dumps(json_safe(value), separators=(",", ":"), allow_nan=False, sort_keys=True)
