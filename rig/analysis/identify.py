"""Grey-box identification of the motor-pendulum from sampled angle and input (issue 25).

The model is eq. 8 plus Coulomb friction,

    θ̈ = −a1 θ − a2 θ̇ + b0 u − c·sign(θ̇),

whose three linear combinations a1 = m g l/(2J), a2 = (b + Kb Ki/Ra)/J and b0 = Ki/(Ra J) are all
that angle and voltage data can tell apart, and c is the friction torque over J (rad/s²).

* **Output error.** The fit simulates the model from an estimated initial state (θ0, θ̇0) under the
  recorded input (held over each sample, as the amplifier holds it) and minimises the squared
  difference to the measured angle plus an angle offset (the encoder's zero is not the hanging
  rest, which friction leaves anywhere within a few counts). The simulation is the exact ZOH
  discretisation of the linear part with the friction as a piecewise-constant extra input between
  the zeros of θ̇: the simulator's own integration (rig.sim_device.friction), so the fit and the
  simulated bench obey one rule. Velocity is not measured; the encoder's quantisation is the noise.
  With ``nonlinear`` the gravity term is −a1 sin θ, which has no closed-form step: the simulation is
  then RK4, one step a sample (:func:`simulate_nonlinear`, its error stated there).
* **Start.** Output error has local minima for a wrong natural frequency, so the search starts from
  an equation-error regression on Savitzky-Golay derivatives of the angle.
* **Uncertainty.** Standard errors from a bootstrap that reproduces the noise: for a record whose
  residual is the encoder's quantisation, the fitted angle re-quantised with the encoder's zero at a
  random fraction of a count (the count error is a function of the motion, which residual blocks
  moved elsewhere do not keep); otherwise a moving-block bootstrap of the residuals.
* **Validation.** On a held-out tail of the record, simulated on from the estimation part, with the
  NRMSE fit % of MATLAB's ``compare``: 100·(1 − ‖y − ŷ‖/‖y − mean(y)‖).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal, Mapping

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from rig.sim_device.friction import FrictionPlant

__all__ = ["EXCITATIONS", "Fit", "Identification", "Model", "PARAMETERS", "UNITS", "adapt_amplitude",
           "derive_physical", "excitation", "fit", "fit_percent", "identify", "initial_guess",
           "quantisation_step", "simulate", "simulate_nonlinear"]

Mode = Literal["voltage", "torque"]
PARAMETERS = ("a1", "a2", "b0", "coulomb")
UNITS = {"a1": "1/s²", "a2": "1/s", "b0": "rad/(V s²)", "coulomb": "rad/s²"}
TORQUE_UNITS = {"b0": "rad/(N m s²)"}


@dataclass(frozen=True)
class Model:
    """The identified combinations; ``coulomb`` is c, friction torque / J (rad/s²)."""

    a1: float
    a2: float
    b0: float
    coulomb: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in PARAMETERS}


EXCITATIONS = ("chirp", "prbs", "steps")


def excitation(kind: str, duration: float, dt: float, amplitude: float, band: tuple[float, float] = (0.2, 3.0),
               seed: int = 0) -> np.ndarray:
    """The input samples of a unit-shaped excitation scaled to peak ``amplitude``, held per sample.

    * ``chirp``: a linear sweep over ``band`` (Hz), its envelope rising and falling three times
      between 0.4 and 1, so the record holds large and small swings: the Coulomb friction is a
      constant deceleration, the viscous damping one proportional to speed, and only swings of
      several sizes tell them apart;
    * ``prbs``: a random ±1 sequence switching at most every 1/(2·band[1]) s, each level held a
      geometric number of switch slots, times the same envelope;
    * ``steps``: levels drawn uniformly in [−1, 1] (the largest scaled to 1), each held
      1/band[0]/2 … 1/band[0] s.
    """
    if kind not in EXCITATIONS:
        raise ValueError(f"excitation: {kind!r} is not one of {', '.join(EXCITATIONS)}")
    lo, hi = band
    if not 0.0 < lo < hi < 0.5 / dt:
        raise ValueError(f"band: {lo:g}..{hi:g} Hz must rise within (0, {0.5 / dt:g}) Hz")
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    envelope = 0.4 + 0.6 * (0.5 - 0.5 * np.cos(2.0 * np.pi * 3.0 * t / duration))
    rng = np.random.default_rng(seed)
    if kind == "chirp":
        shape = envelope * np.sin(2.0 * np.pi * (lo * t + (hi - lo) * t * t / (2.0 * duration)))
    elif kind == "prbs":
        slot = max(1, int(round(0.5 / hi / dt)))
        levels = np.where(rng.random(-(-n // slot)) < 0.5, -1.0, 1.0)
        shape = envelope * np.repeat(levels, slot)[:n]
    else:
        shape = np.empty(n)
        k = 0
        while k < n:
            hold = int(round(rng.uniform(0.5, 1.0) / lo / dt))
            shape[k:k + hold] = rng.uniform(-1.0, 1.0)
            k += hold
        shape /= np.max(np.abs(shape))          # the largest level is the amplitude
    return amplitude * shape


def adapt_amplitude(peak_counts: Callable[[float], float], start: float, limit_v: float, min_counts: float,
                    max_counts: float, tries: int = 8) -> tuple[float, list[tuple[float, float]]]:
    """The excitation amplitude: from ``start`` V, raised until the motion ``peak_counts(A)`` (a trial
    run's largest excursion from rest, in counts) reaches ``min_counts``, and lowered whenever it
    passes ``max_counts`` (the margin below the angle limit). Friction holds small excitations
    still and a resonance magnifies others about 10× over a ±30 % plant range, so the amplitude is
    found on the plant, not assumed. Returns the amplitude and the (amplitude, counts) trials;
    ValueError if no amplitude within ``limit_v`` gives a usable motion."""
    if not 0.0 < start <= limit_v:
        raise ValueError(f"amplitude: the start {start:g} V must be in (0, {limit_v:g}] V")
    if not 0.0 < min_counts < max_counts:
        raise ValueError("amplitude: the motion window must satisfy 0 < min_counts < max_counts")
    trials: list[tuple[float, float]] = []
    a, low, high = start, 0.0, math.inf       # low: largest amplitude too small; high: smallest too large
    target = math.sqrt(min_counts * max_counts)
    for _ in range(tries):
        counts = peak_counts(a)
        trials.append((a, counts))
        if min_counts <= counts <= max_counts:
            return a, trials
        if counts > max_counts:
            high = a
        else:
            low = a
        guess = a * target / counts if counts > 0.0 else 4.0 * a
        guess = min(max(guess, 0.25 * a), 4.0 * a)        # friction makes the response non-proportional
        if not low < guess < high:
            guess = 0.5 * (low + high) if math.isfinite(high) else 2.0 * low
        a = min(guess, limit_v)
        if a == limit_v and trials[-1][0] == limit_v:
            break
    raise ValueError(f"excitation: no amplitude up to {limit_v:g} V moved the pendulum between "
                     f"{min_counts:g} and {max_counts:g} counts (trials: "
                     + ", ".join(f"{x:.3g} V → {c:.0f}" for x, c in trials) + ")")


def simulate(model: Model, theta0: float, omega0: float, u: np.ndarray, dt: float,
             nonlinear: bool = False) -> np.ndarray:
    """θ at the sample instants under ``u[k]`` held over sample k, from (θ0, θ̇0); ``nonlinear``:
    with the gravity term −a1 sin θ (:func:`simulate_nonlinear`)."""
    if nonlinear:
        return simulate_nonlinear(model, theta0, omega0, u, dt)
    plant = FrictionPlant(model.a1, model.a2, model.b0, model.coulomb)
    return np.asarray(plant.simulate(float(theta0), float(omega0), u.tolist(), dt))


def simulate_nonlinear(model: Model, theta0: float, omega0: float, u: np.ndarray, dt: float) -> np.ndarray:
    """θ̈ = −a1 sin θ − a2 θ̇ + b0 u − c·sign(θ̇) at the sample instants, one classical RK4 step per
    sample (u held over it). sin θ has no closed-form step; at 1 kHz and the pendulum's ~1 Hz the
    RK4 step's error is of order (ω·dt)⁵ per step (tests/test_identify_nonlinear.py: within 1e-10 rad of
    scipy's DOP853 over a 4 s frictionless excitation of 0.39 rad swings). Friction takes θ̇'s sign at
    the step's start; a step in which θ̇ reverses ends stuck (θ̇ = 0) when the net drive
    |b0 u − a1 sin θ| cannot overcome c (the simulator's stick rule), else it keeps the old sign for
    the rest of that step: first order at each reversal, so with friction the fit is that
    approximation (the simulator has no nonlinear friction plant to compare it with)."""
    a1, a2, b0, c = (float(x) for x in (model.a1, model.a2, model.b0, model.coulomb))
    th, om = float(theta0), float(omega0)
    h, h2, h6 = dt, 0.5 * dt, dt / 6.0
    sin = math.sin
    out = [0.0] * len(u)
    for k, v in enumerate(u.tolist()):
        out[k] = th
        bu = b0 * v
        s = (om > 0.0) - (om < 0.0)
        if s == 0:
            net = bu - a1 * sin(th)
            if abs(net) <= c:
                continue                      # stuck: friction holds it
            s = 1 if net > 0.0 else -1
        f = bu - c * s
        k1 = f - a1 * sin(th) - a2 * om
        o2 = om + h2 * k1
        k2 = f - a1 * sin(th + h2 * om) - a2 * o2
        o3 = om + h2 * k2
        k3 = f - a1 * sin(th + h2 * o2) - a2 * o3
        o4 = om + h * k3
        k4 = f - a1 * sin(th + h * o3) - a2 * o4
        th_new = th + h6 * (om + 2.0 * o2 + 2.0 * o3 + o4)
        om = om + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        th = th_new
        if c > 0.0 and om * s < 0.0 and abs(bu - a1 * sin(th)) <= c:
            om = 0.0
    return np.asarray(out)


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """MATLAB ``compare``'s NRMSE fit: 100·(1 − ‖y − ŷ‖/‖y − mean(y)‖), 100 for a perfect model."""
    spread = float(np.linalg.norm(y - np.mean(y)))
    return 100.0 * (1.0 - float(np.linalg.norm(y - y_hat)) / spread) if spread > 0.0 else math.nan


@dataclass(frozen=True)
class Fit:
    """One output-error fit: the model, initial state, offset, and the simulated angle."""

    model: Model
    theta0: float
    omega0: float
    offset: float
    y_hat: np.ndarray           # simulated measurement, θ̂ + offset, over the fitted samples
    cost: float                 # ½ Σ residual²
    nfev: int

    @property
    def vector(self) -> np.ndarray:
        m = self.model
        return np.array([m.a1, m.a2, m.b0, m.coulomb, self.theta0, self.omega0])


def initial_guess(y: np.ndarray, u: np.ndarray, dt: float, nonlinear: bool = False) -> tuple[Model, float, float]:
    """An equation-error estimate: θ̈ regressed on θ, θ̇, u, sign(θ̇) and a constant (the offset
    times a1), with the derivatives from a Savitzky-Golay fit over about 41 ms. Biased by the
    smoothing, but near enough the optimum that the output-error search converges."""
    window = max(7, int(round(0.041 / dt)) | 1)
    th = savgol_filter(y, window, 3)
    om = savgol_filter(y, window, 3, deriv=1, delta=dt)
    acc = savgol_filter(y, window, 3, deriv=2, delta=dt)
    # u[k] acts over [k, k+1): its value at sample k is the mean of the two holds around it
    u_mid = np.concatenate(([u[0]], 0.5 * (u[:-1] + u[1:])))
    us = savgol_filter(u_mid, window, 3)
    keep = slice(window, len(y) - window)
    speed = np.abs(om[keep])
    moving = speed > 0.05 * float(np.max(speed)) if speed.size else speed
    gravity = np.sin(th) if nonlinear else th     # (the offset's constant is then approximate)
    regressors = np.column_stack([-gravity, -om, us, -np.sign(om), np.ones_like(th)])[keep][moving]
    coef, *_ = np.linalg.lstsq(regressors, acc[keep][moving], rcond=None)
    a1, a2, b0, c, k = (float(x) for x in coef)
    a1, b0 = max(a1, 1e-3), max(b0, 1e-6)
    offset = k / a1
    return Model(a1, max(a2, 0.0), b0, max(c, 0.0)), float(th[0] - offset), float(om[0])


def _residual_fn(y: np.ndarray, u: np.ndarray, dt: float, nonlinear: bool = False):
    """The output-error residual as a function of (a1, a2, b0, c, θ0, θ̇0); the offset is
    projected out (the mean residual), being linear."""
    def residual(p: np.ndarray) -> np.ndarray:
        theta = simulate(Model(*p[:4]), p[4], p[5], u, dt, nonlinear)
        r = y - theta
        return r - r.mean()
    return residual


_LOWER = np.array([1e-6, 0.0, 1e-9, 0.0, -np.inf, -np.inf])
_RESTARTS = 4


def fit(y: np.ndarray, u: np.ndarray, dt: float, start: np.ndarray | None = None, nonlinear: bool = False) -> Fit:
    """Output-error least squares of the model on measured angle ``y`` under input ``u``
    (``nonlinear``: gravity −a1 sin θ)."""
    y, u = np.asarray(y, float), np.asarray(u, float)
    if start is None:
        m0, th0, om0 = initial_guess(y, u, dt, nonlinear)
        start = np.array([m0.a1, m0.a2, m0.b0, m0.coulomb, th0, om0])
    start = np.maximum(start, _LOWER)
    residual = _residual_fn(y, u, dt, nonlinear)
    def solve(x0: np.ndarray):
        return least_squares(residual, x0, bounds=(_LOWER, np.inf), x_scale="jac", method="trf",
                             xtol=1e-10, ftol=1e-12, gtol=1e-10, max_nfev=400)
    sol = solve(start)
    nfev = int(sol.nfev)
    # The cost has kinks where a velocity reversal moves across a sample (the friction switches), and
    # trf can end on its step tolerance at one of them short of the minimum (seen: twice the cost,
    # a2 off by 1.5 %). A restart from the point, with a fresh trust region, continues; at a true
    # minimum it stops after a few evaluations.
    for _ in range(_RESTARTS):
        again = solve(sol.x)
        nfev += int(again.nfev)
        if not again.cost < sol.cost * (1.0 - 1e-9):
            break
        sol = again
    p = sol.x
    model = Model(*(float(x) for x in p[:4]))
    theta = simulate(model, p[4], p[5], u, dt, nonlinear)
    offset = float(np.mean(y - theta))
    return Fit(model, float(p[4]), float(p[5]), offset, theta + offset, float(sol.cost), nfev)


@dataclass(frozen=True)
class Identification:
    """A fit on the estimation part, its bootstrap standard errors and the validation."""

    fit: Fit
    stderr: dict[str, float]
    fit_percent: float               # on the held-out validation part
    n_estimation: int                # samples fitted; the rest validate
    y_validation_hat: np.ndarray     # simulated measurement over the validation part
    replicates: np.ndarray           # bootstrap estimates, one row per replicate (a1, a2, b0, c)
    dt: float
    bootstrap: str = "block"         # "quantisation" (the count re-drawn) or "block" (residual blocks)
    step: float | None = None        # the encoder's step found in the record (rad), if it is quantised
    nonlinear: bool = False          # fitted with the gravity term −a1 sin θ


def quantisation_step(y: np.ndarray) -> float | None:
    """The step of a quantised record: the smallest gap between its distinct values, when every
    value lies a whole number of such steps from the lowest (to 1e-6 of a step); None otherwise."""
    levels = np.unique(np.asarray(y, float))
    if levels.size < 3:
        return None
    step = float(np.min(np.diff(levels)))
    k = (levels - levels[0]) / step
    return step if step > 0.0 and bool(np.all(np.abs(k - np.round(k)) < 1e-6)) else None


# The record counts as quantisation-limited when its residual RMS is within this factor of a
# uniform quantiser's step/√12: then any other noise has under half the quantisation's variance.
QUANTISATION_LIMITED = 1.2


def _block_resample(r: np.ndarray, block: int, rng: np.random.Generator) -> np.ndarray:
    """Residuals rebuilt from randomly started blocks of ``block`` consecutive samples."""
    n = len(r)
    block = max(1, min(block, n))
    starts = rng.integers(0, n - block + 1, size=-(-n // block))
    return np.concatenate([r[s:s + block] for s in starts])[:n]


def identify(y: np.ndarray, u: np.ndarray, dt: float, holdout: float = 0.25, n_boot: int = 20,
             block_s: float = 0.5, seed: int = 0, nonlinear: bool = False) -> Identification:
    """Fit the first (1 − ``holdout``) of the record, bootstrap it ``n_boot`` times, and score the
    rest as MATLAB's compare does.

    The bootstrap reproduces the measurement noise. When the record is quantised and its residual
    is what the quantisation alone leaves (``QUANTISATION_LIMITED``), that noise is the encoder's
    count: a deterministic function of the angle, largest in effect where the pendulum turns
    slowly inside one count cell, which is also where the friction and the damping are told apart.
    Residual blocks moved to random places lose that alignment with the motion (it understated
    a2's spread about 1.5×), so each replicate instead re-quantises the fitted model's angle with
    the encoder's zero moved by a uniform random fraction of a count (the zero's place under the
    rest is arbitrary) and refits. Otherwise (noise other than the count) the residuals are
    resampled in moving blocks of ``block_s`` seconds."""
    y, u = np.asarray(y, float), np.asarray(u, float)
    if y.shape != u.shape or y.ndim != 1:
        raise ValueError("identify: angle and input must be 1-D records of one length")
    if not 0.0 < holdout < 0.9:
        raise ValueError("holdout: must be in (0, 0.9)")
    n_est = int(round(len(y) * (1.0 - holdout)))
    if n_est < int(round(2.0 / dt)):
        raise ValueError("identify: the estimation part is under 2 s of samples")
    best = fit(y[:n_est], u[:n_est], dt, nonlinear=nonlinear)
    theta = simulate(best.model, best.theta0, best.omega0, u, dt, nonlinear) + best.offset
    y_val_hat = theta[n_est:]
    score = fit_percent(y[n_est:], y_val_hat)
    residuals = y[:n_est] - best.y_hat
    step = quantisation_step(y[:n_est])
    rms = float(np.sqrt(np.mean(residuals ** 2)))
    quantised = step is not None and rms <= QUANTISATION_LIMITED * step / math.sqrt(12.0)
    rng = np.random.default_rng(seed)
    block = int(round(block_s / dt))
    reps = np.empty((n_boot, len(PARAMETERS)))
    for i in range(n_boot):
        if quantised:
            y_star = step * np.floor((best.y_hat + rng.uniform(0.0, step)) / step)
        else:
            y_star = best.y_hat + _block_resample(residuals, block, rng)
        reps[i] = fit(y_star, u[:n_est], dt, start=best.vector, nonlinear=nonlinear).vector[:4]
    stderr = {k: float(np.std(reps[:, j], ddof=1)) if n_boot > 1 else math.nan
              for j, k in enumerate(PARAMETERS)}
    return Identification(best, stderr, score, n_est, y_val_hat, reps, dt,
                          "quantisation" if quantised else "block", step, nonlinear)


GIVEN_NAMES = ("Ra", "Ki", "J")


def derive_physical(model: Model, mode: Mode, g: float, given: Mapping[str, float],
                    back_emf: float = 0.0) -> dict[str, float]:
    """The physical set behind the combinations, *derived* (not measured): J, b, m·l, Ki = Kb, Ra and
    the friction torque. In voltage mode the three combinations fix five unknowns only with two of
    Ra, Ki and J given (a datasheet's); in torque mode u is the torque itself, so b0 = 1/J, and
    ``back_emf`` = Kb·Ki/Ra of the profile's conversion (the V-equivalent's back-EMF term it takes
    out, which the identified a2 holds) is taken out of b."""
    if mode == "torque":
        J = 1.0 / model.b0
        return {"J": J, "b": model.a2 * J - back_emf, "ml": 2.0 * J * model.a1 / g,
                "friction_torque": model.coulomb * J}
    names = set(given)
    unknown = names - set(GIVEN_NAMES)
    if unknown:
        raise ValueError(f"--given {sorted(unknown)[0]}: not one of {', '.join(GIVEN_NAMES)}")
    if len(names) != 2:
        raise ValueError(f"--given: voltage mode needs exactly two of {', '.join(GIVEN_NAMES)} "
                         f"(got {len(names)})")
    for k, v in given.items():
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"--given {k}={v:g}: must be a positive number")
    if names == {"Ra", "Ki"}:
        Ra, Ki = given["Ra"], given["Ki"]
        J = Ki / (Ra * model.b0)
    elif names == {"J", "Ki"}:
        J, Ki = given["J"], given["Ki"]
        Ra = Ki / (model.b0 * J)
    else:
        J, Ra = given["J"], given["Ra"]
        Ki = model.b0 * Ra * J
    return {"J": J, "b": model.a2 * J - Ki * Ki / Ra, "ml": 2.0 * J * model.a1 / g, "Ki": Ki, "Kb": Ki,
            "Ra": Ra, "friction_torque": model.coulomb * J}
