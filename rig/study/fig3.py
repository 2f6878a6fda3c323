"""Fig. 3: magnitude and phase of the ZOH and the causal FOH against frequency.

The 2 Hz values and the marked points are *measured* by running rig.sensing's hold objects
(``hold_frequency_response``); the continuous curves are the closed forms, which the tests
show agree with the measurement to ~1e-11.
"""
from __future__ import annotations

import cmath
from dataclasses import dataclass

import numpy as np

from rig.sensing import hold_frequency_response, hold_frequency_response_analytic

HOLDS = ("zoh", "foh")


@dataclass(frozen=True)
class HoldPoint:
    kind: str
    f_hz: float
    magnitude: float
    phase: float          # rad


def measured_points(period: float, freqs_hz: tuple[float, ...], precise_hz: float) -> list[HoldPoint]:
    """Measured points; ``precise_hz`` (the reference frequency) with the full 1000-point grid per
    period (error ~1e-11), the plot markers with 100 (~1e-9 at 2 Hz, ample for a plot)."""
    out = []
    for kind in HOLDS:
        for f in freqs_hz:
            h = hold_frequency_response(kind, f, period, oversample=1000 if f == precise_hz else 100)
            out.append(HoldPoint(kind, f, abs(h), cmath.phase(h)))
    return out


def curves(period: float, n: int = 400) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Frequencies up to Nyquist and the complex response of each hold (closed form)."""
    ny = 0.5 / period
    f = np.unique(np.concatenate((np.linspace(0.0, ny, n + 1)[1:], np.geomspace(ny * 1e-3, ny, n))))
    return f, {k: np.array([hold_frequency_response_analytic(k, fi, period) for fi in f]) for k in HOLDS}


def marker_freqs(period: float) -> tuple[float, ...]:
    """Integer-Hz points (exact whole-cycle records) from 1 Hz to below Nyquist."""
    ny = 0.5 / period
    return tuple(float(f) for f in (1, 2, 5, 10, 20, 50, 100, 200, 300, 400) if f < ny)
