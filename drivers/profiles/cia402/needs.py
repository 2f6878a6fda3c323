"""Every object the cia402 bring-up reads or writes, whether it may be absent, and why.

One list for the two that must agree on it: the bring-up (profile.System.configure), which
refuses in one line before any SDO transfer when a required object is not in a node's EDS,
and ``rig probe``, which reports each one as found on the device. An object CiA 301/402/406
allows to be absent is optional here, and the bring-up then uses the standard's meaning
(cia406.default_range for 0x6002; code sequence clockwise, the reset value, for 0x6000).
0x1016 and 0x6007, on which the drive's safety rests, are required unless cia402.yaml's
drive.safety_opt_out states a reason; 0x1018's vendor/product only when cia402.yaml pins them.
"""
from __future__ import annotations

from dataclasses import dataclass

from rig.drivers.profiles.cia402.config import Cia402Config


@dataclass(frozen=True)
class Need:
    """One object of one node: how the bring-up uses it (read, write, mapped into a PDO, or only
    reported by the probe) and, if it must be there, why."""

    role: str          # "drive" | "encoder"
    index: int
    sub: int
    use: str           # "read" | "write" | "mapped" | "reported"
    required: bool
    why: str

    @property
    def label(self) -> str:
        return f"0x{self.index:04X}:{self.sub:02X}"


def needs(cfg: Cia402Config) -> list[Need]:
    """The objects of ``cfg``'s bring-up and run, in the order the bring-up uses them."""
    d = cfg.drive
    torque = d.operation == "torque"
    safe = d.safety_opt_out is None
    preset = cfg.encoder.zero == "preset"
    opted = "" if safe else f" (absent: drive.safety_opt_out, reason: {d.safety_opt_out.reason})"
    out = [
        Need("drive", 0x1000, 0, "read", True, "device type: must be a CiA 402 drive"),
        Need("encoder", 0x1000, 0, "read", True, "device type: must be a CiA 406 encoder"),
    ]
    for role, ident in (("drive", d.identity), ("encoder", cfg.encoder.identity)):
        for sub, key in ((1, "vendor"), (2, "product")):
            if getattr(ident, key) is not None:
                out.append(Need(role, 0x1018, sub, "read", True, f"identity {key}: pinned by {role}.identity.{key}"))
    out += [
        Need("encoder", 0x6001, 0, "read", True, "measuring units per revolution: checked against encoder.counts_per_rev"),
        Need("encoder", 0x6002, 0, "read", False, "total measuring range: absent, the encoder type's range (CiA 406)"),
        Need("encoder", 0x6501, 0, "read", False, "single-turn resolution: the range when 0x6002 is absent"),
        Need("encoder", 0x6502, 0, "read", False, "number of revolutions: the range when 0x6002 is absent"),
        Need("encoder", 0x6003, 0, "read", preset,
             "preset value: the count at θ = 0" if preset else "preset value: not used (encoder.zero: rest)"),
        Need("encoder", 0x6000, 0, "read", False, "operating parameters (code sequence): absent, clockwise (reset value)"),
        Need("drive", 0x1017, 0, "write", True, "producer heartbeat time"),
        Need("encoder", 0x1017, 0, "write", True, "producer heartbeat time"),
        Need("drive", 0x1016, 1, "write", safe, "consumer heartbeat of the master: the drive's safety rests on it"
             + opted),
        Need("drive", 0x6007, 0, "write", safe, "abort connection option: the drive's reaction to a lost master"
             + opted),
        Need("drive", 0x6060, 0, "write", True, "modes of operation"),
        Need("drive", 0x6061, 0, "read", True, "modes of operation display: the mode is checked"),
    ]
    if torque:
        out += [Need("drive", 0x6076, 0, "read", True, "motor rated torque: the torque command's unit"),
                Need("drive", 0x60C2, 1, "write", True, "interpolation time period"),
                Need("drive", 0x60C2, 2, "write", True, "interpolation time index"),
                Need("drive", 0x6071, 0, "mapped", True, "target torque (drive RPDO)"),
                Need("drive", 0x6077, 0, "mapped", True, "torque actual value (drive TPDO)")]
    else:
        c, a = d.voltage.command, d.voltage.actual
        out += [Need("drive", c.index, c.subindex, "mapped", True, "voltage command (drive RPDO, drive.voltage.command)"),
                Need("drive", a.index, a.subindex, "mapped", True, "voltage actual (drive TPDO, drive.voltage.actual)")]
    out += [
        Need("encoder", 0x6004, 0, "mapped", True, "position value (encoder TPDO; read at bring-up with encoder.zero: rest)"),
        Need("drive", 0x6040, 0, "mapped", True, "controlword (RPDO, and the 402 walk over SDO)"),
        Need("drive", 0x6041, 0, "mapped", True, "statusword (TPDO, and the 402 walk over SDO)"),
        Need("drive", 0x603F, 0, "read", False, "error code, read when the drive is found in fault"),
        Need("drive", 0x607E, 0, "reported", False, "polarity: reported, not written (the rig's sign is its own)"),
    ]
    return out


def node_of(cfg: Cia402Config, role: str) -> tuple[int, str]:
    """(node-ID, EDS path as configured) of ``role``."""
    n = cfg.drive if role == "drive" else cfg.encoder
    return n.node, n.eds
