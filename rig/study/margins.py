"""Phase margin of the sampled loop for the linear schemes: why a filter or a slow
differentiator costs tracking.

The loop broken at the command: L(z) = P(z) S(z) (K1 + K2 D(z)), with P the ZOH-discretised
plant of eq. 8 (command applied over the period it was computed in, as in lockstep), S the
sensing stage (ZOH 1; FOH (1 + lead) - lead z^-1; times the low-pass for +filter) and D the
dirty derivative - all built from the rig's own objects' coefficients.  Where the filter and
the differentiator sit (angle or error) does not enter: the reference is outside the loop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.sim_device.plant import PendulumParams

from ..model import discretise
from ..sensing import SecondOrderLowPass, VelocityConfig, VelocityEstimator


@dataclass(frozen=True)
class Margin:
    crossover_hz: float      # gain crossover: the last frequency where |L| falls through 1
    phase_margin_deg: float  # 180 + arg L at the crossover; <= 0 means unstable


def loop_margin(params: PendulumParams, period: float, gains: tuple[float, float], scheme: str,
                foh_lead: float, filter_cutoff_hz: float, filter_damping: float,
                velocity_cutoff_hz: float) -> Margin:
    if scheme not in ("zoh", "foh", "zoh+filter", "foh+filter"):
        raise ValueError(f"no linear loop model for scheme {scheme!r}")
    T = period
    f = np.logspace(-1, math.log10(0.5 / T * 0.999), 20000)
    z = np.exp(1j * 2 * math.pi * f * T)
    phi, gam = discretise(params, T)
    # theta/V = [1 0] (zI - phi)^-1 gam, the 2x2 inverse written out
    (p11, p12), (p21, p22) = phi
    g1, g2 = gam[0, 0], gam[1, 0]
    det = (z - p11) * (z - p22) - p12 * p21
    plant = ((z - p22) * g1 + p12 * g2) / det
    s = np.ones_like(z) if scheme.startswith("zoh") else (1.0 + foh_lead) - foh_lead / z
    if scheme.endswith("+filter"):
        lp = SecondOrderLowPass(T, filter_cutoff_hz, filter_damping)
        b, a = lp.b, lp.a
        s = s * (b[0] + b[1] / z + b[2] / z ** 2) / (a[0] + a[1] / z + a[2] / z ** 2)
    ve = VelocityEstimator(T, VelocityConfig(cutoff_hz=velocity_cutoff_hz))
    d = (ve.b[0] + ve.b[1] / z) / (ve.a[0] + ve.a[1] / z)
    loop = plant * s * (gains[0] + gains[1] * d)
    mag = np.abs(loop)
    above = mag >= 1.0
    idx = np.nonzero(above[:-1] & ~above[1:])[0]          # last crossing down through |L| = 1
    if len(idx) == 0:
        return Margin(float("nan"), float("nan"))
    i = int(idx[-1])
    pm = 180.0 + math.degrees(float(np.angle(loop[i])))
    pm = (pm + 180.0) % 360.0 - 180.0
    return Margin(float(f[i]), pm)
