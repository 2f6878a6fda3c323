"""The rig's CAN layout, loaded from ``configs/can.yaml`` into precompiled frame codecs.

Both the rig's drivers and the simulated devices build their frames from this one
definition, so the two sides can never disagree on ids, byte order or scaling.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.configs import CONFIG_DIR
from typing import Literal

from .strict_config import ConfigError, load_dataclass, read_yaml

DEFAULT_LAYOUT = CONFIG_DIR / "can.yaml"

_STRUCT_CODES = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i", "f32": "f"}
_INT_RANGES = {"u8": (0, 0xFF), "i8": (-0x80, 0x7F), "u16": (0, 0xFFFF), "i16": (-0x8000, 0x7FFF),
               "u32": (0, 0xFFFFFFFF), "i32": (-0x80000000, 0x7FFFFFFF)}

# Names of the frames the code relies on; the layout file must define each of them.
REQUIRED_FRAMES = ("nmt", "sync", "encoder_position", "amplifier_command", "amplifier_status",
                   "encoder_emcy", "amplifier_emcy", "master_heartbeat", "encoder_heartbeat",
                   "amplifier_heartbeat", "sim_truth")

# The fields each frame's codec is packed/unpacked with, in order, and the types the code can
# pack into them (drivers and sim_device call pack/unpack positionally: a removed, added,
# reordered or retyped field would be a struct.error or a wrong value at run time).
_SIGNED = ("i16", "i32")
REQUIRED_FIELDS: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "nmt": (("command", ("u8",)), ("node", ("u8",))),
    "sync": (("counter", ("u8",)),),
    "encoder_position": (("position", _SIGNED), ("sync_counter", ("u8",)), ("status", ("u8",))),
    "amplifier_command": (("controlword", ("u16",)), ("voltage", ("i16",))),
    "amplifier_status": (("statusword", ("u16",)), ("current", ("i16",)), ("voltage", ("i16",))),
    "encoder_emcy": (("error_code", ("u16",)), ("error_register", ("u8",)), ("vendor", ("bytes5",))),
    "amplifier_emcy": (("error_code", ("u16",)), ("error_register", ("u8",)), ("vendor", ("bytes5",))),
    "master_heartbeat": (("state", ("u8",)),),
    "encoder_heartbeat": (("state", ("u8",)),),
    "amplifier_heartbeat": (("state", ("u8",)),),
    "sim_truth": (("angle", ("f32",)), ("velocity", ("f32",))),
}
MAX_COUNTS_PER_REV = 1 << 24   # 24-bit encoders exist; finer is no optical encoder

# CANopen constants (CiA 301 / CiA 402 subset used by the rig).
NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82
STATE_BOOTUP, STATE_STOPPED, STATE_OPERATIONAL, STATE_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
CW_ENABLE_OPERATION, CW_SHUTDOWN, CW_FAULT_RESET = 0x000F, 0x0006, 0x0080
SW_READY, SW_OPERATION_ENABLED, SW_FAULT, SW_WARNING, SW_VOLTAGE_LIMIT = 1 << 0, 1 << 1, 1 << 3, 1 << 7, 1 << 11
ENC_READY, ENC_FAULT, ENC_INVALID = 1 << 0, 1 << 1, 1 << 2
EMCY_NO_ERROR, EMCY_OVERCURRENT, EMCY_OVERVOLTAGE, EMCY_MASTER_LOST, EMCY_HARDWARE = 0x0000, 0x2310, 0x3210, 0x8130, 0x5000
EMCY_TEXT = {EMCY_NO_ERROR: "error reset / no error", EMCY_OVERCURRENT: "over-current",
             EMCY_OVERVOLTAGE: "over-voltage", EMCY_MASTER_LOST: "master lost (heartbeat/SYNC timeout)",
             EMCY_HARDWARE: "device hardware fault"}


# CiA 301 error-code classes (high nibble, or high byte for 0xFFxx), for codes not in EMCY_TEXT
EMCY_CLASSES = {0x1: "generic error", 0x2: "current", 0x3: "voltage", 0x4: "temperature",
                0x5: "device hardware", 0x6: "device software", 0x7: "additional modules",
                0x8: "monitoring / communication", 0x9: "external error"}


def emcy_text(code: int) -> str:
    """Decoded CiA 301 emergency code: the exact meaning if known, else its class."""
    if code in EMCY_TEXT:
        return EMCY_TEXT[code]
    if code >> 8 == 0xFF:
        return f"device-specific error 0x{code:04X}"
    cls = EMCY_CLASSES.get(code >> 12)
    return f"{cls} error 0x{code:04X}" if cls else f"error code 0x{code:04X}"


@dataclass(frozen=True)
class FieldSpec:
    name: str
    type: str
    scale: float = 1.0
    unit: str = ""
    doc: str = ""

    def validate(self) -> None:
        n = self.type[5:]
        if self.type not in _STRUCT_CODES and not (self.type.startswith("bytes") and n.isdigit()
                                                   and n.isascii() and 1 <= int(n) <= 8):
            raise ValueError(f"type: unknown field type {self.type[:40]!r} "
                             f"(use {', '.join(_STRUCT_CODES)} or bytes1..bytes8)")
        if not (0 < self.scale <= 1e6 and math.isfinite(self.scale)):
            raise ValueError(f"scale: must be a positive number up to 1e6, got {self.scale:g}")

    @property
    def struct_code(self) -> str:
        return _STRUCT_CODES.get(self.type) or f"{self.type[5:]}s"


@dataclass(frozen=True)
class FrameSpec:
    cob_id: int
    sender: str
    when: str
    fields: list[FieldSpec]

    def validate(self) -> None:
        if not 0 <= self.cob_id <= 0x7FF:
            raise ValueError(f"cob_id: 0x{self.cob_id:X} is not an 11-bit CAN id")
        if not self.fields:
            raise ValueError("fields: a frame needs at least one field")
        if struct.calcsize("<" + "".join(f.struct_code for f in self.fields)) > 8:
            raise ValueError("fields: more than 8 data bytes")


@dataclass(frozen=True)
class Nodes:
    master: int
    encoder: int
    amplifier: int

    def validate(self) -> None:
        seen: dict[int, str] = {}
        for name in ("master", "encoder", "amplifier"):
            node = getattr(self, name)
            if not 1 <= node <= 127:
                raise ValueError(f"{name}: CANopen node id must be 1..127")
            if node in seen:
                raise ValueError(f"{name}: node id 0x{node:02X} is also {seen[node]}'s")
            seen[node] = name

    def as_dict(self) -> dict[str, int]:
        return {"master": self.master, "encoder": self.encoder, "amplifier": self.amplifier}


@dataclass(frozen=True)
class LayoutSpec:
    nodes: Nodes
    frames: dict[str, FrameSpec]
    byte_order: Literal["little"] = "little"
    bitrate: int = 1_000_000
    heartbeat_period_ms: int = 100
    amplifier_master_timeout_ms: int = 20
    encoder_counts_per_rev: int = 4000
    sync_counter_overflow: int = 240

    def validate(self) -> None:
        missing = [n for n in REQUIRED_FRAMES if n not in self.frames]
        if missing:
            raise ValueError(f"frames: missing frame(s) {', '.join(missing)}")
        problem = check_frame_fields(self.frames)
        if problem:
            raise ValueError(f"frames: {problem}")
        problem = check_id_collisions(layout_id_uses(self.nodes.as_dict(), self.frames))
        if problem:
            raise ValueError(f"frames: {problem}")
        if not 4 <= self.encoder_counts_per_rev <= MAX_COUNTS_PER_REV:
            raise ValueError(f"encoder_counts_per_rev: must be 4..{MAX_COUNTS_PER_REV}")
        pos = self.frames["encoder_position"].fields[0]
        lo, hi = _INT_RANGES[pos.type]
        if self.encoder_counts_per_rev > hi:
            raise ValueError(f"encoder_counts_per_rev: one revolution ({self.encoder_counts_per_rev} counts) "
                             f"does not fit the {pos.type} position field (max {hi})")
        if not 2 <= self.sync_counter_overflow <= 240:
            raise ValueError("sync_counter_overflow: CANopen allows 2..240")
        if not 1_000 <= self.bitrate <= 1_000_000:
            raise ValueError("bitrate: classic CAN runs at 1 kbit/s .. 1 Mbit/s")
        if not 0 < self.heartbeat_period_ms <= 0xFFFF:
            raise ValueError("heartbeat_period_ms: must be 1..65535 ms (CiA 301 producer heartbeat time)")
        if not 0 < self.amplifier_master_timeout_ms <= 0xFFFF:
            raise ValueError("amplifier_master_timeout_ms: must be 1..65535 ms (CiA 301 consumer heartbeat time)")


def check_frame_fields(frames: Mapping[str, FrameSpec],
                       required: Mapping[str, tuple[tuple[str, tuple[str, ...]], ...]] = REQUIRED_FIELDS
                       ) -> str | None:
    """Each frame the code packs must have exactly the fields (names, order, types) it packs."""
    for frame, want in required.items():
        spec = frames.get(frame)
        if spec is None:
            continue
        got = [f.name for f in spec.fields]
        names = [n for n, _ in want]
        if got != names:
            return f"{frame}.fields: must be {', '.join(names)} in this order, got {', '.join(got) or 'none'}"
        for i, (f, (name, types)) in enumerate(zip(spec.fields, want)):
            if f.type not in types:
                return f"{frame}.fields[{i}] ({name}): type {f.type!r}, must be {' or '.join(types)}"
    return None


@dataclass(frozen=True)
class IdUse:
    """One CAN id a layout or profile uses, and what for. ``function`` names the use
    (e.g. "encoder heartbeat"): two uses of one function on the same id are one use."""

    cob_id: int
    what: str
    function: str


def node_id_uses(nodes: Mapping[str, int]) -> list[IdUse]:
    """The CiA 301 predefined-connection-set ids every node occupies: EMCY 0x080+n, the SDO
    server's response 0x580+n and request 0x600+n, heartbeat/boot-up 0x700+n."""
    out = []
    for name, n in nodes.items():
        out += [IdUse(0x080 + n, f"{name} EMCY (0x080+node)", f"{name} emcy"),
                IdUse(0x580 + n, f"{name} SDO response (0x580+node)", f"{name} sdo tx"),
                IdUse(0x600 + n, f"{name} SDO request (0x600+node)", f"{name} sdo rx"),
                IdUse(0x700 + n, f"{name} heartbeat (0x700+node)", f"{name} heartbeat")]
    return out


def frame_id_uses(frames: Mapping[str, Any], nodes: Iterable[str] = ()) -> list[IdUse]:
    """The frames' ids; ``NODE_emcy``/``NODE_heartbeat`` frames are that node's EMCY/heartbeat."""
    node_names = set(nodes)
    out = []
    for name, spec in frames.items():
        node, _, kind = name.partition("_")
        function = f"{node} {kind}" if node in node_names and kind in ("emcy", "heartbeat") else f"frame {name}"
        out.append(IdUse(spec.cob_id, f"frame {name}", function))
    return out


def layout_id_uses(nodes: Mapping[str, int], frames: Mapping[str, Any]) -> list[IdUse]:
    return frame_id_uses(frames, nodes) + node_id_uses(nodes)


def check_id_collisions(uses: Iterable[IdUse]) -> str | None:
    """The first pair of different uses of one CAN id, or a node function on two ids; None if clean.

    Works on whatever ids a layout or profile declares (a CiA 402 profile passes its PDOs and
    nodes), so the rule is written once.
    """
    by_id: dict[int, IdUse] = {}
    by_function: dict[str, IdUse] = {}
    for use in uses:
        other = by_id.get(use.cob_id)
        if other is not None and other.function != use.function:
            return f"{other.what} and {use.what} share CAN id 0x{use.cob_id:03X}"
        by_id.setdefault(use.cob_id, use)
        prev = by_function.get(use.function)
        if prev is not None and prev.cob_id != use.cob_id and not use.function.startswith("frame "):
            a, b = (prev, use) if prev.what.startswith("frame") else (use, prev)
            return f"{a.what} has CAN id 0x{a.cob_id:03X}, but {b.what} is 0x{b.cob_id:03X}"
        by_function.setdefault(use.function, use)
    return None


class FrameCodec:
    """Packs and unpacks one frame kind with a precompiled ``struct.Struct``.

    ``pack``/``unpack`` work on raw integers (fast, for the 1 kHz path); ``encode``/``decode``
    apply the layout's scaling for code that thinks in engineering units.
    """

    def __init__(self, name: str, spec: FrameSpec) -> None:
        self.name = name
        self.cob_id = spec.cob_id
        self.spec = spec
        self.struct = struct.Struct("<" + "".join(f.struct_code for f in spec.fields))
        self.dlc = self.struct.size
        self.field_names = tuple(f.name for f in spec.fields)
        self.scales = tuple(f.scale for f in spec.fields)
        self._ranges = tuple(_INT_RANGES.get(f.type) for f in spec.fields)
        self.pack = self.struct.pack
        self.unpack = self.struct.unpack

    def encode(self, *values: float | int | bytes) -> bytes:
        """Scale engineering values to raw integers, saturating at the field's range."""
        raw = []
        for value, scale, rng in zip(values, self.scales, self._ranges):
            if rng is None:
                raw.append(value)
                continue
            n = round(value / scale) if scale != 1.0 else int(value)
            raw.append(min(max(n, rng[0]), rng[1]))
        return self.struct.pack(*raw)

    def decode(self, data: bytes | bytearray) -> dict[str, float | int | bytes]:
        """Raw bytes → {field: scaled value}; raises ValueError naming the frame on a bad length."""
        if len(data) != self.dlc:
            raise ValueError(f"frame {self.name} (0x{self.cob_id:03X}): DLC {len(data)}, expected {self.dlc}")
        out: dict[str, float | int | bytes] = {}
        for name, scale, value in zip(self.field_names, self.scales, self.struct.unpack(bytes(data))):
            out[name] = value * scale if scale != 1.0 else value
        return out


@dataclass(frozen=True)
class CanLayout:
    """The loaded layout: node ids, timing constants and one codec per frame."""

    spec: LayoutSpec
    source: str
    codecs: dict[str, FrameCodec] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, fspec in self.spec.frames.items():
            self.codecs[name] = FrameCodec(name, fspec)

    def __getattr__(self, name: str) -> FrameCodec:
        codecs = self.__dict__.get("codecs", {})
        if name in codecs:
            return codecs[name]
        raise AttributeError(name)

    @property
    def nodes(self) -> Nodes:
        return self.spec.nodes

    @property
    def counts_per_rev(self) -> int:
        return self.spec.encoder_counts_per_rev

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / self.spec.encoder_counts_per_rev

    def name_of(self, cob_id: int) -> str | None:
        for name, codec in self.codecs.items():
            if codec.cob_id == cob_id:
                return name
        return None

    def ids(self, *names: str) -> list[int]:
        return [self.codecs[n].cob_id for n in names]


def layout_from(data: dict[str, Any], source: str) -> CanLayout:
    """A parsed can.yaml mapping → a validated layout."""
    return CanLayout(spec=load_dataclass(LayoutSpec, data, source), source=source)


def load_layout(path: Path | str | None = None) -> CanLayout:
    """Load and validate a CAN layout file (default: the repository's configs/can.yaml)."""
    path = Path(path) if path is not None else DEFAULT_LAYOUT
    return layout_from(read_yaml(path), str(path))


__all__ = ["CanLayout", "ConfigError", "FrameCodec", "load_layout", "emcy_text"]
