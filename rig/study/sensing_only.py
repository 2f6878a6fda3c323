"""Table 2, sensing only: the reference 0.1 sin(4 pi t) through the encoder and each scheme.

No plant, no loop: the pendulum is assumed to follow the reference exactly, the encoder
quantises it at every sample instant k T (configs: can.yaml counts per revolution, sim.yaml
quantiser), and the scheme (configs: control.yaml sensing) turns the counts into an angle.
Two readings of "peak-to-peak error against the continuous reference":

* ``discrete`` - what the rig's controller uses: the scheme's output at tick k against the
  reference at the instant the controller pairs it with (t_k + T/2 with ``feedforward_at:
  mid``, else t_k).  For the filtered schemes this is the discrete Tustin filter the loop runs.
* ``continuous`` - the paper's Simulink picture (Fig. 7): each hold's continuous
  reconstruction (ZOH staircase, FOH ramps, ...) on a fine grid inside every period against
  the continuous sine; the filtered schemes put the *analogue* 2nd-order low-pass (same
  cutoff and damping) after the reconstruction, integrated exactly for piecewise-linear input.

``filter_input: error`` filters reference - reconstruction instead (see rig.sensing), so
the filter's lag is not counted against the known reference.  The model-based ``kalman``
scheme is fed the voltage that makes eq. 8 follow the reference (V_d at mid-hold).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy import signal

from rig.plant import PendulumParams

from rig.config.load import RigConfig
from rig.control.model import feedforward
from rig.sensing import FilteredSensing, SensingConfig, make_sensing
from rig.analysis.stats import pp_percent, steady_state_slice

OVERSAMPLE = 20          # grid points per period for the continuous reading
RECORD_CYCLES = 4        # reference cycles evaluated after the settle time


@dataclass(frozen=True)
class SensingOnlySetup:
    period: float
    amplitude: float
    frequency: float
    resolution: float | None           # rad per count; None = no quantisation
    quantiser: str                     # floor | round (the simulated encoder's)
    sensing: SensingConfig
    plant: PendulumParams
    ref_offset: float                  # fraction of T after the sample the controller compares at
    settle_time: float

    @classmethod
    def from_config(cls, cfg: RigConfig) -> "SensingOnlySetup":
        c = cfg.control
        return cls(period=c.loop.period, amplitude=c.trajectory.amplitude, frequency=c.trajectory.frequency,
                   resolution=cfg.layout.rad_per_count, quantiser=cfg.sim.quantiser,
                   sensing=c.sensing.sensing_config(), plant=cfg.plant,
                   ref_offset=0.5 if c.controller.feedforward_at == "mid" else 0.0,
                   settle_time=c.loop.settle_time)

    def replace(self, **changes: object) -> "SensingOnlySetup":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class SensingOnlyRow:
    scheme: str
    discrete_pp: float       # % of the reference's peak-to-peak
    continuous_pp: float


def _reference(s: SensingOnlySetup, t: np.ndarray) -> np.ndarray:
    return s.amplitude * np.sin(2.0 * math.pi * s.frequency * t)


def _quantise(s: SensingOnlySetup, theta: np.ndarray) -> np.ndarray:
    if s.resolution is None:
        return theta.copy()
    q = theta / s.resolution
    return (np.round(q) if s.quantiser == "round" else np.floor(q)) * s.resolution


def _analogue_lowpass(u_start: np.ndarray, u_end: np.ndarray, h: float, cutoff_hz: float,
                      damping: float) -> np.ndarray:
    """wn^2/(s^2 + 2 zeta wn s + wn^2) driven by a signal linear over each step of length h.

    Exact discretisation for piecewise-linear input (augmented matrix exponential), run as
    two IIR filters with lfilter; zero initial state (the settle time covers the transient).
    Returns the output at the start of every step.
    """
    wn = 2.0 * math.pi * cutoff_hz
    a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * damping * wn]])
    b = np.array([0.0, wn * wn])
    m = np.zeros((4, 4))
    m[:2, :2], m[:2, 2], m[2, 3] = a * h, b * h, 1.0
    e = scipy.linalg.expm(m)
    phi, g0, g1 = e[:2, :2], e[:2, 2], e[:2, 3]          # x+ = phi x + g0 u + g1 (u_end - u)
    c = np.array([[1.0, 0.0]])
    y = np.zeros(len(u_start))
    for gain, u in ((g0 - g1, u_start), (g1, u_end)):
        num, den = signal.ss2tf(phi, gain.reshape(2, 1), c, np.zeros((1, 1)))
        # strictly proper: y[k] = C x[k] depends on the inputs of steps before k only
        y += signal.lfilter(num[0], den, u)
    return y


def _run_scheme(scheme: str, s: SensingOnlySetup, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Per tick: output y[k]; the hold's continuous reconstruction at OVERSAMPLE+1 points of [0, T]
    (a scheme without ``reconstruct``: its output held over the period); whether it is a hold
    followed by the low-pass (whose continuous reading runs the analogue filter)."""
    T = s.period
    cfg = s.sensing
    sensing = make_sensing(scheme, T, cfg, resolution=s.resolution, plant=s.plant)
    filtered = isinstance(sensing, FilteredSensing)
    hold = sensing.hold if filtered else sensing
    k = np.arange(n)
    x = _quantise(s, _reference(s, k * T))
    t_out = (k + s.ref_offset) * T
    ref = _reference(s, t_out)
    w = 2.0 * math.pi * s.frequency
    tm = (k + 0.5) * T
    a = s.amplitude
    v_d = [feedforward(s.plant, a * math.sin(w * ti), a * w * math.cos(w * ti), -a * w * w * math.sin(w * ti))
           for ti in tm]
    command = getattr(sensing, "command", None)
    taus = [j * T / OVERSAMPLE for j in range(OVERSAMPLE + 1)]
    y = np.empty(n)
    recon = np.empty((n, OVERSAMPLE + 1))
    sensing.reset(float(x[0]), float(ref[0]))
    rec = getattr(hold, "reconstruct", None)
    for i in range(n):
        y[i] = sensing.update(float(x[i]), float(ref[i]))
        recon[i] = [rec(tau) for tau in taus] if rec is not None else y[i]
        if command is not None:
            command(v_d[i])
    return y, recon, ref, filtered


def sensing_only_row(scheme: str, s: SensingOnlySetup) -> SensingOnlyRow:
    T = s.period
    per_cycle = round(1.0 / (s.frequency * T))
    n = int(math.ceil(s.settle_time / T)) + RECORD_CYCLES * per_cycle
    y, recon, ref, filtered = _run_scheme(scheme, s, n)
    t_ticks = np.arange(n) * T
    window = steady_state_slice(t_ticks, s.settle_time, s.frequency, T)
    discrete = pp_percent((ref - y)[window], s.amplitude)

    # continuous: fine grid [kT, (k+1)T] per period, both ends (left limit at (k+1)T)
    h = T / OVERSAMPLE
    grid = t_ticks[:, None] + np.arange(OVERSAMPLE + 1)[None, :] * h
    theta = _reference(s, grid)
    err = theta - recon
    if filtered:
        on_error = s.sensing.filter_input == "error"
        sig = err if on_error else recon
        start, end = sig[:, :-1].ravel(), sig[:, 1:].ravel()
        f = _analogue_lowpass(start, end, h, s.sensing.filter_cutoff_hz, s.sensing.filter_damping)
        f = f.reshape(n, OVERSAMPLE)
        err = f if on_error else theta[:, :-1] - f
    continuous = pp_percent(err[window].ravel(), s.amplitude)
    return SensingOnlyRow(scheme, discrete, continuous)


def table2(s: SensingOnlySetup, schemes: tuple[str, ...]) -> list[SensingOnlyRow]:
    return [sensing_only_row(scheme, s) for scheme in schemes]
