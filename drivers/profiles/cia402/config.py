"""configs/cia402.yaml: a CiA 402 drive and a CiA 406 encoder on one bus, as dataclasses.

The object dictionaries come from the EDS/DCF files it names (paths relative to the file);
what the devices really hold is read back over SDO at bring-up and used from there.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from rig.config_io.rig_file import params_from
from rig.plant import PendulumParams
from rig.config_io.types import HeartbeatMs, NodeId

from rig.config_io.strict_yaml import ConfigError, load_dataclass, read_yaml

# CANopen data types the command/actual objects may have → (struct code, bits)
OBJECT_TYPES: dict[str, tuple[str, int]] = {"i16": ("h", 16), "i32": ("i", 32), "u16": ("H", 16),
                                            "u32": ("I", 32), "i8": ("b", 8)}


@dataclass(frozen=True)
class ObjectRef:
    """One object of the drive: index, sub-index, type and the SI value of one raw unit."""

    index: Annotated[int, Field(ge=0x1000, le=0xFFFF)]
    subindex: Annotated[int, Field(ge=0, le=0xFF)] = 0
    type: Literal["i8", "i16", "i32", "u16", "u32"] = "i16"
    scale: Annotated[float, Field(gt=0)] = 0.001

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

    mode: Annotated[int, Field(ge=-128, le=-1)] = -1     # manufacturer-specific: a negative INTEGER8
    command: ObjectRef = field(default_factory=lambda: ObjectRef(0x2010))
    actual: ObjectRef = field(default_factory=lambda: ObjectRef(0x2011))

    def __post_init__(self) -> None:
        """The command object must resolve 1 mV."""
        if not self.command.scale <= 0.001:
            raise ValueError("command: the command object needs at least 1 mV resolution (scale <= 0.001)")


@dataclass(frozen=True)
class TorqueMode:
    """Cyclic synchronous torque (0x6060 = 10): target torque 0x6071, torque actual 0x6077, in
    per-mille of the rated torque 0x6076 (read from the drive)."""

    mode: int = 10
    interpolation_period_ms: int = 1     # 0x60C2 (sub 1 value, sub 2 index −3: ms); 0 = loop.period


U32 = Annotated[int, Field(ge=0, le=0xFFFFFFFF)]


@dataclass(frozen=True)
class Identity:
    """The identity (0x1018) a node must have: vendor-ID (sub 1) and product code (sub 2) as the
    vendor's EDS states them; None: not checked. A mismatch is a refusal at bring-up and a blocker
    in rig probe, so a config written for one bench never drives another."""

    vendor: U32 | None = None
    product: U32 | None = None

    @property
    def pinned(self) -> bool:
        return self.vendor is not None or self.product is not None


@dataclass(frozen=True)
class SafetyOptOut:
    """Running a drive whose EDS lacks 0x1016 (its heartbeat consumer of the master) or 0x6007 (its
    reaction to a lost master), on which rig's safety rests: only with a stated reason, printed in the
    bring-up summary and recorded in the session."""

    reason: str

    def __post_init__(self) -> None:
        """An empty reason is no reason."""
        if not self.reason.strip():
            raise ValueError("reason: state why the drive may run without 0x1016/0x6007 (an empty reason is refused)")


@dataclass(frozen=True)
class DriveConfig:
    node: NodeId = 0x20
    eds: str = "eds/drive.eds"
    heartbeat_ms: Annotated[int, Field(ge=0, le=0xFFFF)] = 100     # 0x1017
    consumer_timeout_ms: HeartbeatMs = 25      # 0x1016 sub 1: T, > 1.5 × master heartbeat
    abort_option: Literal[1, 2, 3] = 2         # 0x6007: 1 fault, 2 disable voltage, 3 quick stop
    operation: Literal["voltage", "torque"] = "voltage"
    rpdo_transmission: Literal[1, 255] = 255   # 255 asynchronous (on reception), 1 synchronous (next SYNC)
    fault_reset: bool = True                   # reset a drive found in fault at bring-up (rising edge bit 7)
    voltage: VoltageMode = field(default_factory=VoltageMode)
    torque: TorqueMode = field(default_factory=TorqueMode)
    identity: Identity = field(default_factory=Identity)       # 0x1018 pinned (optional)
    safety_opt_out: SafetyOptOut | None = None                  # run without 0x1016/0x6007, with a reason


@dataclass(frozen=True)
class EncoderConfig:
    node: NodeId = 0x10
    eds: str = "eds/encoder.eds"
    heartbeat_ms: int = 100
    counts_per_rev: Annotated[int, Field(gt=0)] = 4000     # must match 0x6001 on the device
    # θ = 0: rest, the count with the pendulum still at bring-up (the hanging equilibrium the model
    # assumes); preset, the encoder's 0x6003 (writing 0x6003 sets the current position to it, so
    # reading it says nothing of where the pendulum hangs)
    zero: Literal["rest", "preset"] = "rest"
    identity: Identity = field(default_factory=Identity)       # 0x1018 pinned (optional)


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
    master_node: NodeId = 0x01
    master_heartbeat_ms: HeartbeatMs = 10
    sync_cob_id: int = 0x080
    # 0x1019 on the nodes; the rig's lockstep time counts SYNCs by it, so never 0 (no counter)
    sync_counter_overflow: Annotated[int, Field(ge=2, le=240)] = 240
    sdo_timeout_s: Annotated[float, Field(gt=0, le=30)] = 1.0   # per SDO response (canopen's 0.3 s is too short in the VM)
    sdo_retries: Annotated[int, Field(ge=1, le=10)] = 3
    sim_truth_cob_id: int = 0x5F0              # the simulator's true angle (never sent by real devices)
    drive: DriveConfig = field(default_factory=DriveConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    simulated: SimulatedDrive = field(default_factory=SimulatedDrive)
    motor: MotorConstants | None = None        # from rig.yaml's plant beside this file (torque mode)
    source: str = ""                           # the file it was read from (EDS paths are relative to it)

    def __post_init__(self) -> None:
        """Three node ids, and a consumer timeout one late heartbeat does not trip."""
        if self.drive.node == self.encoder.node or self.master_node in (self.drive.node, self.encoder.node):
            raise ValueError("drive.node: master, drive and encoder need three different node ids")
        if not self.drive.consumer_timeout_ms > 1.5 * self.master_heartbeat_ms:
            raise ValueError(f"drive: consumer_timeout_ms {self.drive.consumer_timeout_ms} must exceed 1.5 × "
                             f"master_heartbeat_ms {self.master_heartbeat_ms} (one late heartbeat must not trip it)")

    def eds_path(self, name: str) -> Path:
        p = Path(name)
        return p if p.is_absolute() else Path(self.source).parent / p


def load_cia402(path: Path | str) -> Cia402Config:
    data = read_yaml(path)
    for key in ("source", "motor"):
        if key in data:
            raise ConfigError(str(path), key, "unknown key")
    cfg = load_dataclass(Cia402Config, dict(data, source=str(path)), str(path))
    rig_yaml = Path(path).parent / "rig.yaml"
    if rig_yaml.is_file():
        cfg = dataclasses.replace(cfg, motor=load_motor(rig_yaml, cfg.drive.operation))
    elif cfg.drive.operation == "torque":
        raise ConfigError(str(path), "drive.operation", f"torque mode needs the motor constants of {rig_yaml}")
    for what, eds in (("drive.eds", cfg.drive.eds), ("encoder.eds", cfg.encoder.eds)):
        if not cfg.eds_path(eds).is_file():
            raise ConfigError(str(path), what, f"EDS/DCF file {cfg.eds_path(eds)} not found")
    return cfg


def load_motor(rig_yaml: Path, mode: str | None = None) -> MotorConstants:
    """Ki, Kb, Ra of the model's plant, resolved from rig.yaml as the rig does (rig.config_io.plant_source)."""
    return motor_of(params_from(read_yaml(rig_yaml), str(rig_yaml), mode))


def motor_of(plant: PendulumParams) -> MotorConstants:
    return MotorConstants(plant.Ki, plant.Kb, plant.Ra)


def with_plant(cfg: Cia402Config, plant: PendulumParams) -> Cia402Config:
    """This config converting with ``plant``'s motor constants: the rig's resolved plant, its
    ``--set plant.*`` overrides included, rather than rig.yaml's file as read from disk."""
    return dataclasses.replace(cfg, motor=motor_of(plant))
