"""The rig's CAN layout, loaded from ``configs/can.yaml`` into precompiled frame codecs.

Both the rig's drivers and the simulated devices build their frames from this one
definition, so the two sides can never disagree on ids, byte order or scaling.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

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
        if self.type not in _STRUCT_CODES and not (self.type.startswith("bytes") and self.type[5:].isdigit()):
            raise ValueError(f"type: unknown field type {self.type!r} "
                             f"(use {', '.join(_STRUCT_CODES)} or bytesN)")
        if not (self.scale > 0 and math.isfinite(self.scale)):
            raise ValueError(f"scale: must be a positive number, got {self.scale}")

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
        if struct.calcsize("<" + "".join(f.struct_code for f in self.fields)) > 8:
            raise ValueError("fields: more than 8 data bytes")


@dataclass(frozen=True)
class Nodes:
    master: int
    encoder: int
    amplifier: int

    def validate(self) -> None:
        for name in ("master", "encoder", "amplifier"):
            if not 1 <= getattr(self, name) <= 127:
                raise ValueError(f"{name}: CANopen node id must be 1..127")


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
        seen: dict[int, str] = {}
        for name, spec in self.frames.items():
            if spec.cob_id in seen:
                raise ValueError(f"frames: {name} and {seen[spec.cob_id]} share cob_id 0x{spec.cob_id:03X}")
            seen[spec.cob_id] = name
        if self.encoder_counts_per_rev <= 0:
            raise ValueError("encoder_counts_per_rev: must be positive")
        if not 2 <= self.sync_counter_overflow <= 240:
            raise ValueError("sync_counter_overflow: CANopen allows 2..240")
        if self.heartbeat_period_ms <= 0 or self.amplifier_master_timeout_ms <= 0:
            raise ValueError("heartbeat_period_ms: heartbeat period and master timeout must be positive")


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


def load_layout(path: Path | str | None = None) -> CanLayout:
    """Load and validate a CAN layout file (default: the repository's configs/can.yaml)."""
    path = Path(path) if path is not None else DEFAULT_LAYOUT
    return layout_from_mapping(read_yaml(path), str(path))


def layout_from_mapping(data: dict, source: str) -> CanLayout:
    """A layout from can.yaml's parsed mapping (``source`` names the file in errors)."""
    return CanLayout(spec=load_dataclass(LayoutSpec, data, source), source=source)


__all__ = ["CanLayout", "ConfigError", "FrameCodec", "layout_from_mapping", "load_layout", "emcy_text"]
