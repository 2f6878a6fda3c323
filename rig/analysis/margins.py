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
den(L) + num(L).

``kalman`` is linear too: its controller (observer update, the lead-ahead output built with the
last command as the guess for this hold, the gains on the observer's angle and velocity, and the
observer's propagation with the command sent) is a linear state-space system from the sample to
the command, built from the very coefficients the loop's KalmanSensing object uses
(:func:`observer_controller`); its transfer function takes the place of S(z)(K1 + K2 D(z)).

``edge`` has no linear model (its output moves only at count transitions and is clamped into
the count cell at every sample: a quantiser, with no small-signal gain; its fit weights depend on
how many crossings the window holds). What holds exactly: its sample-instant estimate lies in the
count cell of the sample, so with ``foh_lead = 0`` the edge loop IS the ZOH loop plus a
disturbance bounded by one count - bounded when the ZOH loop is stable, divergent when it is
not. So ``edge`` is checked on the ZOH loop (its ``Scheme.checked_as``); with ``foh_lead > 0`` the
added lead x slope term is not covered by any check (docs/faults.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.plant import PendulumParams
from rig.sim_device.plant import LinearPlant

from rig.sensing import SensingConfig, derivative_coefficients, registry as sensing_registry
from rig.sensing.base import ObserverModel, Scheme

if TYPE_CHECKING:
    from rig.config.load import RigConfig

def linear_schemes() -> tuple[str, ...]:
    """The schemes with a loop stage: those whose module declares a ``loop_stage``."""
    return sensing_registry.linear_names()


def has_loop_model(spec: Scheme) -> bool:
    """Whether the stability model covers the scheme: a loop stage, a linear observer, or checked as
    a scheme that is covered (``Scheme.observer``, ``Scheme.checked_as``)."""
    if spec.checked_as is not None:
        return has_loop_model(sensing_registry.get(spec.checked_as))
    return spec.loop_stage is not None or spec.observer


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


def _ss_transfer(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of the SISO c (zI - a)^-1 b + d, by det(zI - a + b c) = det(zI - a)(1 + c (zI - a)^-1 b);
    den = det(zI - a) keeps every state's mode (none cancelled), so den + num of a loop are its
    whole characteristic polynomial."""
    den = np.poly(a)
    num = np.poly(a - np.outer(b, c)) - den + d * den
    return num, den


def observer_controller(model: ObserverModel, gains: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of an observer scheme's controller from the sample θ[k] to -V_a[k] (reference,
    feed-forward and the cell-centre offset are outside the loop), from the coefficients the
    scheme's Sensing object runs on (``loop_model()``, e.g. rig.sensing.schemes.kalman). State s = (θ̂, ω̂, d̂, u[k-1]) before tick k:
    x⁺ = (I - l c) x̂ + l θ;  V_a = -k1 (o_θ·x⁺ + g1 u[k-1]) - k2 (o_ω·x⁺ + g2 u[k-1]);
    x̂' = Φ x⁺ + Γ V_a;  u' = V_a  (KalmanSensing.update, ControlLaw.update, KalmanSensing.command)."""
    p11, p12, g1, p21, p22, g2 = model.output
    phi = np.array(model.phi).reshape(3, 3)
    gam = np.array(model.gam)
    l = np.array(model.gain)
    k1, k2 = gains
    i_lc = np.eye(3) - np.outer(l, [1.0, 0.0, 0.0])
    kx = -(k1 * np.array([p11, p12, g1]) + k2 * np.array([p21, p22, g2]))   # V_a = kx·x⁺ + ku u[k-1]
    ku = -(k1 * g1 + k2 * g2)
    a = np.zeros((4, 4))
    a[:3, :3] = phi @ i_lc + np.outer(gam, kx @ i_lc)
    a[:3, 3] = gam * ku
    a[3, :3], a[3, 3] = kx @ i_lc, ku
    b = np.concatenate([phi @ l + gam * (kx @ l), [kx @ l]])
    c = np.concatenate([kx @ i_lc, [ku]])
    num, den = _ss_transfer(a, b, c, float(kx @ l))
    return -num, den


def observer_loop_model(params: PendulumParams, period: float, gains: tuple[float, float], sensing,
                      feedback: bool = True) -> LoopModel:
    """An observer scheme's (kalman) whole sampled loop: L(z) = P(z) C(z), C from :func:`observer_controller`."""
    (p11, p12, p21, p22), (g1, g2) = LinearPlant(params).transition(period)
    p_num = np.array([g1, -p22 * g1 + p12 * g2])
    p_den = np.array([1.0, -(p11 + p22), p11 * p22 - p12 * p21])
    c_num, c_den = observer_controller(sensing.loop_model(), gains if feedback else (0.0, 0.0))
    return LoopModel(num=np.polymul(p_num, c_num), den=np.polymul(p_den, c_den))


def control_loop_model(control, plant: PendulumParams, resolution: float) -> LoopModel:
    """The model of one control config's loop, every scheme (edge: the ZOH loop, module docstring)."""
    c, sc = control.controller, control.sensing
    T = control.loop.period
    spec = sensing_registry.get(sc.scheme)
    if spec.observer:
        from rig.sensing import make_sensing      # lazy: the observer's design needs scipy
        sensing = make_sensing(sc.scheme, T, sc.sensing_config(), resolution=resolution, plant=plant)
        return observer_loop_model(plant, T, c.gains, sensing, c.feedback)
    scheme = spec.checked_as or sc.scheme
    return loop_model(plant, T, c.gains, scheme, sc.foh_lead, sc.filter_cutoff_hz, sc.filter_damping,
                      sc.velocity_cutoff_hz, c.feedback, None if spec.checked_as else sc.options)


def config_loop_model(cfg: "RigConfig") -> LoopModel | None:
    """The model of a resolved config's loop: a scheme with a ``loop_stage``, kalman (its observer) and
    edge (its ZOH loop); None for a scheme without one (a plugin that declares no stage)."""
    if not has_loop_model(sensing_registry.get(cfg.control.sensing.scheme)):
        return None
    return control_loop_model(cfg.control, cfg.plant, cfg.rad_per_count)


def closed_loop_poles(cfg: "RigConfig") -> np.ndarray | None:
    """z-plane poles of a config's whole sampled closed loop (edge: of the ZOH loop it is checked on)."""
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
