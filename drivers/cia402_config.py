"""configs/cia402.yaml: a CiA 402 drive and a CiA 406 encoder on one bus, as dataclasses.

The object dictionaries come from the EDS/DCF files it names (paths relative to the file);
what the devices really hold is read back over SDO at bring-up and used from there.
"""
from __future__ import annotations

import dataclasses
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from .strict_config import ConfigError, load_dataclass, read_yaml

# CANopen data types the command/actual objects may have → (struct code, bits)
OBJECT_TYPES: dict[str, tuple[str, int]] = {"i16": ("h", 16), "i32": ("i", 32), "u16": ("H", 16),
                                            "u32": ("I", 32), "i8": ("b", 8)}


@dataclass(frozen=True)
class ObjectRef:
    """One object of the drive: index, sub-index, type and the SI value of one raw unit."""

    index: int
    subindex: int = 0
    type: Literal["i8", "i16", "i32", "u16", "u32"] = "i16"
    scale: float = 0.001

    def validate(self) -> None:
        if not 0x1000 <= self.index <= 0xFFFF:
            raise ValueError("index: must be in 0x1000..0xFFFF")
        if not 0 <= self.subindex <= 0xFF:
            raise ValueError("subindex: must be in 0..255")
        if not self.scale > 0:
            raise ValueError("scale: must be positive")

    @property
    def bits(self) -> int:
        return OBJECT_TYPES[self.type][1]

    @property
    def code(self) -> str:
        return OBJECT_TYPES[self.type][0]

    @property
    def raw_range(self) -> tuple[int, int]:
        bits = self.bits
        return (0, (1 << bits) - 1) if self.type.startswith("u") else (-(1 << (bits - 1)), (1 << (bits - 1)) - 1)

    def mapping_entry(self) -> int:
        return (self.index << 16) | (self.subindex << 8) | self.bits


@dataclass(frozen=True)
class VoltageMode:
    """A manufacturer-specific voltage mode (negative 0x6060 value), objects from the vendor's manual."""

    mode: int = -1
    command: ObjectRef = field(default_factory=lambda: ObjectRef(0x2010))
    actual: ObjectRef = field(default_factory=lambda: ObjectRef(0x2011))

    def validate(self) -> None:
        if not -128 <= self.mode <= -1:
            raise ValueError("mode: a manufacturer-specific mode is a negative INTEGER8 (-128..-1)")
        if not self.command.scale <= 0.001:
            raise ValueError("command: the command object needs at least 1 mV resolution (scale <= 0.001)")


@dataclass(frozen=True)
class TorqueMode:
    """Cyclic synchronous torque (0x6060 = 10): target torque 0x6071, torque actual 0x6077, in
    per-mille of the rated torque 0x6076 (read from the drive)."""

    mode: int = 10
    interpolation_period_ms: int = 1     # 0x60C2 (sub 1 value, sub 2 index −3: ms); 0 = loop.period


@dataclass(frozen=True)
class DriveConfig:
    node: int = 0x20
    eds: str = "eds/drive.eds"
    heartbeat_ms: int = 100                    # 0x1017
    consumer_timeout_ms: int = 25              # 0x1016 sub 1: T, > 1.5 × master heartbeat
    abort_option: int = 2                      # 0x6007: 1 fault, 2 disable voltage, 3 quick stop
    operation: Literal["voltage", "torque"] = "voltage"
    rpdo_transmission: int = 255               # 255 asynchronous (on reception), 1 synchronous (next SYNC)
    fault_reset: bool = True                   # reset a drive found in fault at bring-up (rising edge bit 7)
    voltage: VoltageMode = field(default_factory=VoltageMode)
    torque: TorqueMode = field(default_factory=TorqueMode)

    def validate(self) -> None:
        if not 1 <= self.node <= 127:
            raise ValueError("node: must be in 1..127")
        if self.rpdo_transmission not in (1, 255):
            raise ValueError("rpdo_transmission: 255 (asynchronous) or 1 (synchronous)")
        if self.abort_option not in (1, 2, 3):
            raise ValueError("abort_option: 1 (fault), 2 (disable voltage) or 3 (quick stop)")
        if not 0 < self.consumer_timeout_ms <= 0xFFFF:
            raise ValueError("consumer_timeout_ms: must be in 1..65535")
        if not 0 <= self.heartbeat_ms <= 0xFFFF:
            raise ValueError("heartbeat_ms: must be in 0..65535")


@dataclass(frozen=True)
class EncoderConfig:
    node: int = 0x10
    eds: str = "eds/encoder.eds"
    heartbeat_ms: int = 100
    counts_per_rev: int = 4000                 # must match 0x6001 on the device

    def validate(self) -> None:
        if not 1 <= self.node <= 127:
            raise ValueError("node: must be in 1..127")
        if not self.counts_per_rev > 0:
            raise ValueError("counts_per_rev: must be positive")


@dataclass(frozen=True)
class MotorConstants:
    """Ki, Kb, Ra of the motor (rig.yaml's plant): the torque mode's V → torque conversion."""

    Ki: float
    Kb: float
    Ra: float


@dataclass(frozen=True)
class SimulatedDrive:
    """How the simulated drive misbehaves, for tests of the rig's checks (a real bus ignores it)."""

    behaviour: Literal["normal", "refuse_enable", "silent"] = "normal"
    # refuse_enable: stays in "switch on disabled" (as with its enable input open);
    # silent: reports operation enabled but applies 0 V (and reports 0 applied)


@dataclass(frozen=True)
class Cia402Config:
    bitrate: int = 1_000_000
    master_node: int = 0x01
    master_heartbeat_ms: int = 10
    sync_cob_id: int = 0x080
    sync_counter_overflow: int = 240           # 0x1019 on the nodes: 0 = SYNC without counter
    sdo_timeout_s: float = 1.0                 # per SDO response (canopen's 0.3 s is too short in the VM)
    sdo_retries: int = 3
    sim_truth_cob_id: int = 0x5F0              # the simulator's true angle (never sent by real devices)
    drive: DriveConfig = field(default_factory=DriveConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    simulated: SimulatedDrive = field(default_factory=SimulatedDrive)
    motor: MotorConstants | None = None        # from rig.yaml's plant beside this file (torque mode)
    source: str = ""                           # the file it was read from (EDS paths are relative to it)

    def validate(self) -> None:
        if not 1 <= self.master_node <= 127:
            raise ValueError("master_node: must be in 1..127")
        if self.drive.node == self.encoder.node or self.master_node in (self.drive.node, self.encoder.node):
            raise ValueError("drive.node: master, drive and encoder need three different node ids")
        if not 0 < self.master_heartbeat_ms <= 0xFFFF:
            raise ValueError("master_heartbeat_ms: must be in 1..65535")
        if not self.drive.consumer_timeout_ms > 1.5 * self.master_heartbeat_ms:
            raise ValueError(f"drive: consumer_timeout_ms {self.drive.consumer_timeout_ms} must exceed 1.5 × "
                             f"master_heartbeat_ms {self.master_heartbeat_ms} (one late heartbeat must not trip it)")
        if not 0 < self.sdo_timeout_s <= 30 or not 1 <= self.sdo_retries <= 10:
            raise ValueError("sdo_timeout_s: timeout in (0, 30] s, sdo_retries in 1..10")
        if self.sync_counter_overflow not in range(2, 241):
            raise ValueError("sync_counter_overflow: must be in 2..240 (the rig's lockstep time counts SYNCs by it)")

    def eds_path(self, name: str) -> Path:
        p = Path(name)
        return p if p.is_absolute() else Path(self.source).parent / p

    @property
    def sync_struct(self) -> struct.Struct:
        return struct.Struct("<B")


def load_cia402(path: Path | str) -> Cia402Config:
    data = read_yaml(path)
    for key in ("source", "motor"):
        if key in data:
            raise ConfigError(str(path), key, "unknown key")
    cfg = load_dataclass(Cia402Config, dict(data, source=str(path)), str(path))
    rig_yaml = Path(path).parent / "rig.yaml"
    if rig_yaml.is_file():
        cfg = dataclasses.replace(cfg, motor=load_motor(rig_yaml))
    elif cfg.drive.operation == "torque":
        raise ConfigError(str(path), "drive.operation", f"torque mode needs the motor constants of {rig_yaml}")
    for what, eds in (("drive.eds", cfg.drive.eds), ("encoder.eds", cfg.encoder.eds)):
        if not cfg.eds_path(eds).is_file():
            raise ConfigError(str(path), what, f"EDS/DCF file {cfg.eds_path(eds)} not found")
    return cfg


def load_motor(rig_yaml: Path) -> MotorConstants:
    plant = read_yaml(rig_yaml).get("plant") or {}
    try:
        return MotorConstants(float(plant["Ki"]), float(plant["Kb"]), float(plant["Ra"]))
    except (KeyError, TypeError, ValueError):
        raise ConfigError(str(rig_yaml), "plant", "Ki, Kb and Ra are needed for the cia402 torque mode") from None
