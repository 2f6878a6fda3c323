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
from typing import Annotated, Any

from pydantic import Field

from rig.configs import CONFIG_DIR
from typing import Literal

from rig.config_io.strict_yaml import ConfigError, load_dataclass, read_yaml
from rig.config_io.types import HeartbeatMs, NodeId
from rig.drivers.canopen_ids import emcy_id, heartbeat_id, sdo_rx_id, sdo_tx_id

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

# CiA 402-style words and the encoder's status bits of this layout (docs/protocol.md); the CiA 301
# NMT codes, COB-IDs and EMCY meanings come from rig.drivers.canopen_ids
CW_ENABLE_OPERATION, CW_SHUTDOWN, CW_FAULT_RESET = 0x000F, 0x0006, 0x0080
SW_READY, SW_OPERATION_ENABLED, SW_FAULT, SW_WARNING, SW_VOLTAGE_LIMIT = 1 << 0, 1 << 1, 1 << 3, 1 << 7, 1 << 11
ENC_READY, ENC_FAULT, ENC_INVALID = 1 << 0, 1 << 1, 1 << 2


@dataclass(frozen=True)
class FieldSpec:
    name: str
    type: Literal["u8", "i8", "u16", "i16", "u32", "i32", "f32",          # _STRUCT_CODES, or raw bytes
                  "bytes1", "bytes2", "bytes3", "bytes4", "bytes5", "bytes6", "bytes7", "bytes8"]
    scale: Annotated[float, Field(gt=0, le=1e6)] = 1.0
    unit: str = ""
    doc: str = ""

    @property
    def struct_code(self) -> str:
        return _STRUCT_CODES.get(self.type) or f"{self.type[5:]}s"


@dataclass(frozen=True)
class FrameSpec:
    cob_id: Annotated[int, Field(ge=0, le=0x7FF)]          # an 11-bit CAN id
    sender: str
    when: str
    fields: Annotated[list[FieldSpec], Field(min_length=1)]

    def __post_init__(self) -> None:
        """The fields must fit one classic CAN frame."""
        if struct.calcsize("<" + "".join(f.struct_code for f in self.fields)) > 8:
            raise ValueError("fields: more than 8 data bytes")


@dataclass(frozen=True)
class Nodes:
    master: NodeId
    encoder: NodeId
    amplifier: NodeId

    def __post_init__(self) -> None:
        """Each node has its own id."""
        seen: dict[int, str] = {}
        for name, node in self.as_dict().items():
            if seen.setdefault(node, name) != name:
                raise ValueError(f"{name}: node id 0x{node:02X} is also {seen[node]}'s")

    def as_dict(self) -> dict[str, int]:
        return {"master": self.master, "encoder": self.encoder, "amplifier": self.amplifier}


@dataclass(frozen=True)
class LayoutSpec:
    nodes: Nodes
    frames: dict[str, FrameSpec]
    byte_order: Literal["little"] = "little"
    bitrate: Annotated[int, Field(ge=1_000, le=1_000_000)] = 1_000_000    # classic CAN
    heartbeat_period_ms: HeartbeatMs = 100             # CiA 301 producer heartbeat time
    amplifier_master_timeout_ms: HeartbeatMs = 20      # CiA 301 consumer heartbeat time
    encoder_counts_per_rev: Annotated[int, Field(ge=4, le=MAX_COUNTS_PER_REV)] = 4000
    sync_counter_overflow: Annotated[int, Field(ge=2, le=240)] = 240   # what CANopen allows

    def __post_init__(self) -> None:
        """The frames the code needs, their fields, their ids, and a revolution the position field holds."""
        missing = [n for n in REQUIRED_FRAMES if n not in self.frames]
        if missing:
            raise ValueError(f"frames: missing frame(s) {', '.join(missing)}")
        problem = check_frame_fields(self.frames) or check_id_collisions(layout_id_uses(self.nodes.as_dict(),
                                                                                       self.frames))
        if problem:
            raise ValueError(f"frames: {problem}")
        pos = self.frames["encoder_position"].fields[0]
        lo, hi = _INT_RANGES[pos.type]
        if self.encoder_counts_per_rev > hi:
            raise ValueError(f"encoder_counts_per_rev: one revolution ({self.encoder_counts_per_rev} counts) "
                             f"does not fit the {pos.type} position field (max {hi})")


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
        out += [IdUse(emcy_id(n), f"{name} EMCY (0x080+node)", f"{name} emcy"),
                IdUse(sdo_tx_id(n), f"{name} SDO response (0x580+node)", f"{name} sdo tx"),
                IdUse(sdo_rx_id(n), f"{name} SDO request (0x600+node)", f"{name} sdo rx"),
                IdUse(heartbeat_id(n), f"{name} heartbeat (0x700+node)", f"{name} heartbeat")]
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


__all__ = ["CanLayout", "ConfigError", "FrameCodec", "load_layout"]
