"""CiA 406 encoder position: UNSIGNED32 modulo the total measuring range, as a signed count.

0x6004 (position value) wraps modulo 0x6002 (total measuring range), so a pendulum that
swings through zero reads −1 count as range − 1. The rig's count is signed around the
preset 0x6003 (the value the encoder reports at the hanging equilibrium). 0x6000 bit 0 (code
sequence: set, counts increase counter-clockwise) is reported, never applied: the rig's angle is
rig.yaml ``encoder.direction`` × this count (reversing the bit on the device is how a lab
reverses an encoder, and the rig must see it). The simulated encoder computes its 0x6004 from
the physics itself (rig.sim_device.profiles.cia402), not from these functions.
"""
from __future__ import annotations

from dataclasses import dataclass

CODE_SEQUENCE_CCW = 0x0001      # 0x6000 bit 0 (reported only)
SCALING_ON = 0x0004             # 0x6000 bit 2: scaling function control (0x6001/0x6002 apply)
FULL_RANGE = 1 << 32            # an UNSIGNED32 position that only wraps at its own width
SINGLE_TURN = {1}               # CiA 406 encoder types (0x1000 bits 16-31), rig.drivers.scan.ENCODER_TYPES
MULTI_TURN = {2, 3}             # 3: single-turn with an electronic turn count, so it counts whole turns too


# what the bring-up summary and rig probe say when an encoder's EDS lacks one of these objects
OPERATING_ABSENT = "encoder 0x6000 absent: code sequence clockwise (its reset value)"


def range_absent(device_type: int, why: str) -> str:
    return f"encoder 0x6002 absent: {why} (0x1000 = 0x{device_type:08X})"


def default_range(device_type: int, operating: int, units_per_rev: int | None, resolution: int | None,
                  turns: int | None) -> tuple[int, str]:
    """The total measuring range of an encoder without 0x6002, by CiA 406, and why, in words.

    The encoder type is 0x1000's additional information. A single-turn absolute encoder wraps at
    its resolution: 0x6001 (``units_per_rev``) when scaling is on (0x6000 bit 2), else 0x6501
    (``resolution``). A multi-turn one wraps at 0x6501 × 0x6502 (``turns``) when 0x6502 exists,
    else at 2^32. An incremental one, or one of another or unknown type, wraps at 2^32. ``None``:
    the object is not in the EDS."""
    kind = device_type >> 16
    if kind in SINGLE_TURN:
        if operating & SCALING_ON and units_per_rev:
            return units_per_rev, f"single-turn absolute encoder, scaling on: wraps at 0x6001 = {units_per_rev}"
        if resolution:
            return resolution, f"single-turn absolute encoder: wraps at 0x6501 = {resolution}"
        if units_per_rev:
            return units_per_rev, f"single-turn absolute encoder without 0x6501: wraps at 0x6001 = {units_per_rev}"
    if kind in MULTI_TURN and resolution and turns:
        return resolution * turns, f"multi-turn absolute encoder: wraps at 0x6501 × 0x6502 = {resolution} × {turns}"
    what = "multi-turn absolute encoder without 0x6501/0x6502" if kind in MULTI_TURN else \
        "incremental encoder" if kind in (4, 5, 6, 7) else f"encoder type 0x{kind:04X}"
    return FULL_RANGE, f"{what}: wraps at 2^32"


@dataclass(frozen=True)
class PositionScale:
    """What the rig read from the encoder at bring-up."""

    total_range: int            # 0x6002
    preset: int                 # 0x6003

    def __post_init__(self) -> None:
        if not 2 <= self.total_range <= 1 << 32:
            raise ValueError(f"total measuring range 0x6002 = {self.total_range} is out of 2..2^32")
        if not 0 <= self.preset < self.total_range:
            raise ValueError(f"preset 0x6003 = {self.preset} is outside the measuring range 0..{self.total_range - 1}")

    def signed_counts(self, raw: int) -> int:
        """0x6004 as counts from the preset, in (−range/2, range/2], in the encoder's own sense."""
        r = self.total_range
        d = (raw - self.preset) % r
        if d > r // 2:
            d -= r
        return d

    def raw(self, counts: int) -> int:
        """The 0x6004 value an encoder reports ``counts`` from the preset (the inverse)."""
        return (self.preset + counts) % self.total_range


def code_sequence(operating: int) -> str:
    """0x6000 bit 0 in words (CiA 406), for the bring-up summary, the session and rig probe."""
    return "counter-clockwise" if operating & CODE_SEQUENCE_CCW else "clockwise"
