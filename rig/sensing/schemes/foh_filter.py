"""``foh+filter``: the FOH through the second-order low-pass (Fig. 7). One of the paper's four."""
from __future__ import annotations

from rig.sensing.base import Scheme, SchemeInputs, SensingConfig
from rig.sensing.blocks import FilteredSensing, FirstOrderHold, lowpass_stage, make_lowpass
from rig.sensing.schemes import foh


def _build(x: SchemeInputs) -> FilteredSensing:
    return FilteredSensing(FirstOrderHold(x.period, x.config.foh_lead), make_lowpass(x.period, x.config),
                           x.config.filter_input)


def loop_stage(period: float, cfg: SensingConfig, options: None = None):
    return lowpass_stage(foh.loop_stage(period, cfg), period, cfg)


SCHEMES = (Scheme("foh+filter", _build, order=40, paper=True, loop_stage=loop_stage,
                  fields=("foh_lead", "filter_cutoff_hz", "filter_damping", "filter_input", "velocity_cutoff_hz",
                          "velocity_source"),
                  summary="first-order hold, then the 2nd-order low-pass"),)
