"""``foh``: the causal first-order hold, x[k] + (x[k] - x[k-1]) lead (Fig. 6). One of the paper's four."""
from __future__ import annotations

from rig.sensing.base import Scheme, SchemeInputs, SensingConfig
from rig.sensing.blocks import FirstOrderHold


def _build(x: SchemeInputs) -> FirstOrderHold:
    return FirstOrderHold(x.period, x.config.foh_lead)


def loop_stage(period: float, cfg: SensingConfig, options: None = None) -> tuple[list[float], list[float]]:
    """S(z) = (1 + lead) - lead z^-1 = ((1 + lead) z - lead) / z."""
    lead = cfg.foh_lead
    return [1.0 + lead, -lead], [1.0, 0.0]


SCHEMES = (Scheme("foh", _build, order=20, paper=True, loop_stage=loop_stage,
                  fields=("foh_lead", "velocity_cutoff_hz", "velocity_source"),
                  summary="first-order hold: the last two samples' slope extrapolated by foh_lead"),)
