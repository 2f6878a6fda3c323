"""``zoh+filter``: the ZOH through the second-order low-pass (Fig. 7). One of the paper's four."""
from __future__ import annotations

from rig.sensing.base import Scheme, SchemeInputs, SensingConfig
from rig.sensing.blocks import FilteredSensing, ZeroOrderHold, lowpass_stage, make_lowpass
from rig.sensing.schemes import zoh


def _build(x: SchemeInputs) -> FilteredSensing:
    return FilteredSensing(ZeroOrderHold(x.period), make_lowpass(x.period, x.config), x.config.filter_input)


def loop_stage(period: float, cfg: SensingConfig, options: None = None):
    return lowpass_stage(zoh.loop_stage(period, cfg), period, cfg)


SCHEMES = (Scheme("zoh+filter", _build, order=30, paper=True, loop_stage=loop_stage,
                  fields=("filter_cutoff_hz", "filter_damping", "filter_input", "velocity_cutoff_hz",
                          "velocity_source"),
                  summary="zero-order hold, then the 2nd-order low-pass"),)
