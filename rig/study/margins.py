"""The sampled loop of the linear schemes as one model: its closed-loop poles (the start-up
stability check of `rig run`/`rig experiment`, and issue 12's online tuning) and its phase
margin (why a filter or a slow differentiator costs tracking, `rig study`).

The loop broken at the command: L(z) = P(z) S(z) (K1 + K2 D(z)), with P the ZOH-discretised
plant of eq. 8 (the command computed at tick k is held over the one period that follows, as
the simulated amplifier does: the one-tick hold), S the sensing stage - each scheme contributes
its own (``Scheme.loop_stage`` in rig/sensing/schemes/: ZOH 1; FOH (1 + lead) - lead z^-1; times
the low-pass for +filter) - and D the dirty derivative - the plant from the simulator's exact
transition and the filters from the same coefficient designs the loop's objects use
(rig.sensing.blocks).  Where the filter and the differentiator sit (angle or error) does not
enter: the reference is outside the loop.  The closed loop's poles are the roots of
den(L) + num(L).  A scheme without a stage (``edge``, ``kalman``: not linear time-invariant) has
no model.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.plant import PendulumParams
from rig.sim_device.plant import LinearPlant

from ..sensing import SensingConfig, derivative_coefficients, registry as sensing_registry

if TYPE_CHECKING:
    from ..config import RigConfig



def linear_schemes() -> tuple[str, ...]:
    """The schemes with a loop model: those whose module declares a ``loop_stage``."""
    return sensing_registry.linear_names()


@dataclass(frozen=True)
class Margin:
    crossover_hz: float      # gain crossover: the last frequency where |L| falls through 1
    phase_margin_deg: float  # 180 + arg L at the crossover; <= 0 means unstable


@dataclass(frozen=True)
class LoopModel:
    """L(z) = num(z) / den(z), polynomials in z with the highest power first."""

    num: np.ndarray
    den: np.ndarray

    def open_loop(self, z: np.ndarray) -> np.ndarray:
        return np.polyval(self.num, z) / np.polyval(self.den, z)

    def closed_loop_poles(self) -> np.ndarray:
        """Roots of 1 + L(z) = 0 (z-plane; stable when all lie inside the unit circle)."""
        return np.roots(np.polyadd(self.den, self.num))


def loop_model(params: PendulumParams, period: float, gains: tuple[float, float], scheme: str,
               foh_lead: float, filter_cutoff_hz: float, filter_damping: float,
               velocity_cutoff_hz: float, feedback: bool = True, options: Any = None) -> LoopModel:
    """The whole sampled loop of one linear scheme (see the module docstring); ``options``: the
    scheme's own (control.yaml sensing.options), for a scheme that declares them."""
    stage = sensing_registry.loop_stage(scheme, period, SensingConfig(
        filter_cutoff_hz=filter_cutoff_hz, filter_damping=filter_damping, foh_lead=foh_lead), options)
    if stage is None:
        raise ValueError(f"no linear loop model for scheme {scheme!r}")
    (p11, p12, p21, p22), (g1, g2) = LinearPlant(params).transition(period)
    # theta/V = [1 0] (zI - phi)^-1 gam
    p_num = np.array([g1, -p22 * g1 + p12 * g2])
    p_den = np.array([1.0, -(p11 + p22), p11 * p22 - p12 * p21])
    s_num, s_den = (np.asarray(p, dtype=float) for p in stage)
    (d0, d1), (_, da) = derivative_coefficients(period, velocity_cutoff_hz)
    k1, k2 = gains if feedback else (0.0, 0.0)
    # K1 + K2 (d0 z + d1) / (z + da)
    c_num = np.polyadd(k1 * np.array([1.0, da]), k2 * np.array([d0, d1]))
    c_den = np.array([1.0, da])
    return LoopModel(num=np.polymul(np.polymul(p_num, s_num), c_num),
                     den=np.polymul(np.polymul(p_den, s_den), c_den))


def config_loop_model(cfg: "RigConfig") -> LoopModel | None:
    """The model of a resolved config's loop, or None for a scheme without one (edge, kalman)."""
    c = cfg.control
    sc = c.sensing
    if sc.scheme not in linear_schemes():
        return None
    return loop_model(cfg.plant, c.loop.period, c.controller.gains, sc.scheme, sc.foh_lead,
                      sc.filter_cutoff_hz, sc.filter_damping, sc.velocity_cutoff_hz, c.controller.feedback,
                      sc.options)


def closed_loop_poles(cfg: "RigConfig") -> np.ndarray | None:
    """z-plane poles of a config's whole sampled closed loop (None: scheme not modelled)."""
    model = config_loop_model(cfg)
    return None if model is None else model.closed_loop_poles()


def loop_margin(params: PendulumParams, period: float, gains: tuple[float, float], scheme: str,
                foh_lead: float, filter_cutoff_hz: float, filter_damping: float,
                velocity_cutoff_hz: float) -> Margin:
    model = loop_model(params, period, gains, scheme, foh_lead, filter_cutoff_hz, filter_damping,
                       velocity_cutoff_hz)
    f = np.logspace(-1, math.log10(0.5 / period * 0.999), 20000)
    loop = model.open_loop(np.exp(1j * 2 * math.pi * f * period))
    mag = np.abs(loop)
    above = mag >= 1.0
    idx = np.nonzero(above[:-1] & ~above[1:])[0]          # last crossing down through |L| = 1
    if len(idx) == 0:
        return Margin(float("nan"), float("nan"))
    i = int(idx[-1])
    pm = 180.0 + math.degrees(float(np.angle(loop[i])))
    pm = (pm + 180.0) % 360.0 - 180.0
    return Margin(float(f[i]), pm)
