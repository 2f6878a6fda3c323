"""Sensing stage of the 1 kHz control loop: one encoder sample in per tick, one sensed angle out.

* :mod:`.base`      - the tunables (``SensingConfig``), the ``Sensing``/``StateSensing`` protocols
                      the loop calls, and ``Scheme``, the declaration of one scheme;
* :mod:`.blocks`    - holds, second-order low-pass, hold + low-pass, velocity estimator, designs;
* :mod:`.encoder`   - what the rig knows of its encoder (``edge``, ``kalman``);
* :mod:`.frequency` - the holds' measured frequency response (Fig. 3);
* :mod:`.registry`  - every scheme, found by module under :mod:`.schemes` and by the entry-point
                      group ``rig.sensing``; ``make_sensing`` builds one by name;
* :mod:`.schemes`   - one module per scheme: zoh, foh, zoh+filter, foh+filter (the paper's), edge,
                      kalman.

A new scheme is one module declaring ``SCHEMES = (Scheme(name, factory, fields=...),)``, either
dropped into rig/sensing/schemes/ or shipped by another package under the entry point group
``rig.sensing`` (docs/extending.md).  ``SCHEMES`` and ``PAPER_SCHEMES`` here are the registry's
lists, read when first asked for.
"""
from __future__ import annotations

from typing import Any

from rig.sensing.base import Placement, Scheme, SchemeInputs, Sensing, SensingConfig, StateSensing
from rig.sensing.blocks import (FilteredSensing, FirstOrderHold, SecondOrderLowPass, VelocityConfig, VelocityEstimator,
                     ZeroOrderHold, derivative_coefficients, lowpass2_coefficients)
from rig.sensing.registry import make_sensing

__all__ = [
    "SCHEMES",
    "PAPER_SCHEMES",
    "Placement",
    "Scheme",
    "SchemeInputs",
    "StateSensing",
    "SensingConfig",
    "Sensing",
    "ZeroOrderHold",
    "FirstOrderHold",
    "SecondOrderLowPass",
    "FilteredSensing",
    "make_sensing",
    "hold_frequency_response",
    "hold_frequency_response_analytic",
    "VelocityConfig",
    "VelocityEstimator",
    "derivative_coefficients",
    "lowpass2_coefficients",
]


def __getattr__(name: str) -> Any:
    """The registry's lists, and the numpy-using frequency response, on first use only."""
    from rig.sensing import registry
    if name == "SCHEMES":
        return registry.names()
    if name == "PAPER_SCHEMES":
        return registry.paper_names()
    if name in ("hold_frequency_response", "hold_frequency_response_analytic"):
        from rig.sensing import frequency
        return getattr(frequency, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
