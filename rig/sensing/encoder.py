"""What the rig knows of its encoder (resolution, quantiser convention), for the schemes that
reason about count cells (``edge``, ``kalman``), and the output-lead check they share."""
from __future__ import annotations

import math
from dataclasses import dataclass

from rig.sensing.base import Quantiser

__all__ = ["EncoderModel", "check_lead"]


@dataclass(frozen=True)
class EncoderModel:
    """What the rig knows of its encoder: rad per count and how counts relate to the angle.

    ``floor``: count n means n*res <= theta < (n+1)*res (an incremental encoder counting edges);
    ``round``: count n means |theta - n*res| <= res/2.
    """

    resolution: float
    quantiser: Quantiser = "floor"

    def __post_init__(self) -> None:
        if not (self.resolution > 0.0 and math.isfinite(self.resolution)):
            raise ValueError(f"encoder resolution must be > 0 rad, got {self.resolution!r}")
        if self.quantiser not in ("floor", "round"):
            raise ValueError(f"encoder_quantiser must be floor or round, got {self.quantiser!r}")

    @property
    def centre_offset(self) -> float:
        """Cell centre minus the reported value (rad)."""
        return 0.5 * self.resolution if self.quantiser == "floor" else 0.0


def check_lead(lead: float) -> float:
    lead = float(lead)
    if not (0.0 <= lead <= 1.0):
        raise ValueError(f"foh_lead must be in [0, 1] (fraction of the period), got {lead!r}")
    return lead
