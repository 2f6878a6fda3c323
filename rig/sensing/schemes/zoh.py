"""``zoh``: the latest sample, held over the period (eq. 5; lag ~ T/2). One of the paper's four."""
from __future__ import annotations

from rig.sensing.base import Scheme, SchemeInputs, SensingConfig
from rig.sensing.blocks import ZeroOrderHold


def _build(x: SchemeInputs) -> ZeroOrderHold:
    return ZeroOrderHold(x.period)


def loop_stage(period: float, cfg: SensingConfig, options: None = None) -> tuple[list[float], list[float]]:
    """S(z) = 1."""
    return [1.0], [1.0]


SCHEMES = (Scheme("zoh", _build, order=10, paper=True, loop_stage=loop_stage,
                  fields=("velocity_cutoff_hz", "velocity_source"),
                  summary="zero-order hold: the latest sample as is"),)
