"""CiA 406 encoder position: UNSIGNED32 modulo the total measuring range, as a signed count.

0x6004 (position value) wraps modulo 0x6002 (total measuring range), so a pendulum that
swings through zero reads −1 count as range − 1. The rig's angle is signed around the
preset 0x6003 (the value the encoder reports at the hanging equilibrium), and positive
counter-clockwise: 0x6000 bit 0 (code sequence) set means counts increase counter-clockwise.
Both sides use these two functions, so the simulated encoder and the rig agree by construction.
"""
from __future__ import annotations

from dataclasses import dataclass

CODE_SEQUENCE_CCW = 0x0001      # 0x6000 bit 0


@dataclass(frozen=True)
class PositionScale:
    """What the rig read from the encoder at bring-up."""

    total_range: int            # 0x6002
    preset: int                 # 0x6003
    ccw: bool                   # 0x6000 bit 0: counts increase counter-clockwise

    def __post_init__(self) -> None:
        if not 2 <= self.total_range <= 1 << 32:
            raise ValueError(f"total measuring range 0x6002 = {self.total_range} is out of 2..2^32")
        if not 0 <= self.preset < self.total_range:
            raise ValueError(f"preset 0x6003 = {self.preset} is outside the measuring range 0..{self.total_range - 1}")

    def signed_counts(self, raw: int) -> int:
        """0x6004 as counts from the preset, in (−range/2, range/2], positive counter-clockwise."""
        r = self.total_range
        d = (raw - self.preset) % r
        if d > r // 2:
            d -= r
        return d if self.ccw else -d

    def raw(self, counts: int) -> int:
        """The 0x6004 value an encoder reports ``counts`` from the preset (the inverse)."""
        return (self.preset + (counts if self.ccw else -counts)) % self.total_range
