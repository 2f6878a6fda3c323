"""``kalman``: a model-based observer (beyond the paper).

A steady-state Kalman filter on the ZOH-discretised plant of eq. 8, driven by the voltage
actually commanded (the loop calls ``command``), measuring the count cell centre with the
uniform quantisation variance Delta^2/12.  It estimates the angle *and* the velocity, so the
loop uses its velocity instead of the dirty derivative.  A third state, an input-voltage
disturbance modelled as a random walk, absorbs model error (friction, parameter error) without
a bias.  It outputs its estimate ``lead`` of a period after the sample, like the FOH.  The
design (scipy) runs at construction; per-tick work is plain floats.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..base import Scheme, SchemeInputs
from ..encoder import EncoderModel, check_lead

if TYPE_CHECKING:
    import numpy as np

    from rig.plant import PendulumParams

__all__ = ["KalmanConfig", "KalmanSensing", "SCHEMES"]


@dataclass(frozen=True)
class KalmanConfig:
    """Noise model of the ``kalman`` scheme.

    ``input_noise_v``: white voltage noise per sample standing for unmodelled torque (cogging,
    friction ripple, amplifier error).  ``disturbance_rate_v``: how fast (V per sqrt(s)) the
    slowly varying input disturbance (Coulomb friction, parameter error times V_d) may drift.
    """

    input_noise_v: float = 0.1
    disturbance_rate_v: float = 1.0

    def validate(self) -> None:
        if not (self.input_noise_v > 0.0 and math.isfinite(self.input_noise_v)):
            raise ValueError(f"kalman_input_noise_v must be > 0, got {self.input_noise_v!r}")
        if not (self.disturbance_rate_v >= 0.0 and math.isfinite(self.disturbance_rate_v)):
            raise ValueError(f"kalman_disturbance_rate_v must be >= 0, got {self.disturbance_rate_v!r}")


def _zoh_model(params: PendulumParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of eq. 8 under a held voltage for ``dt`` (exact, by the block exponential)."""
    import numpy as np
    import scipy.linalg
    A, B = (np.array(m, dtype=float) for m in params.matrices())
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2] = A, B
    E = scipy.linalg.expm(M * dt)
    return E[:2, :2], E[:2, 2]


class KalmanSensing:
    """Steady-state Kalman filter on x = (theta, omega, d): plant of eq. 8 with input V + d.

    Each tick: ``update(sample)`` corrects the prediction with the count cell centre and returns
    the angle predicted ``lead`` of a period ahead; ``velocity`` is the matching velocity;
    ``command(v)`` then propagates the state over the period with the voltage sent.
    """

    name = "kalman"

    def __init__(self, period: float, params: PendulumParams, encoder: EncoderModel,
                 cfg: KalmanConfig = KalmanConfig(), lead: float = 0.5) -> None:
        # the design on one BLAS thread: its 3x3 LAPACK calls woke OpenBLAS's worker threads, which
        # then spun through the run beside the loop (on 2 cores, a 10 s lockstep kalman run took
        # 180 ms of CPU instead of 95 ms); the same numbers either way (checked bit for bit)
        from threadpoolctl import threadpool_limits
        with threadpool_limits(limits=1, user_api="blas"):
            self._design(period, params, encoder, cfg, lead)

    def _design(self, period: float, params: PendulumParams, encoder: EncoderModel, cfg: KalmanConfig,
                lead: float) -> None:
        import numpy as np                # lazy: listing the schemes must not pay numpy's or scipy's import
        import scipy.linalg

        cfg.validate()
        self.period = float(period)
        self.encoder, self.cfg, self.lead = encoder, cfg, check_lead(lead)
        phi2, gam2 = _zoh_model(params, self.period)
        phi = np.zeros((3, 3))
        phi[:2, :2], phi[:2, 2], phi[2, 2] = phi2, gam2, 1.0     # d acts like the input voltage
        gam = np.array([gam2[0], gam2[1], 0.0])
        c = np.array([[1.0, 0.0, 0.0]])
        q = cfg.input_noise_v ** 2 * np.outer(gam, gam)
        q[2, 2] += cfg.disturbance_rate_v ** 2 * self.period
        q += 1e-18 * np.eye(3)                                  # keep the Riccati equation definite
        r = np.array([[encoder.resolution ** 2 / 12.0]])         # uniform quantisation noise
        p = scipy.linalg.solve_discrete_are(phi.T, c.T, q, r)   # prior covariance
        self.gain = (p @ c.T / (c @ p @ c.T + r).item()).ravel()  # measurement update x += L*(y - theta)
        self.phi, self.gam = phi, gam
        ph, gh = _zoh_model(params, self.lead * self.period)     # to the output instant
        self._out = (float(ph[0, 0]), float(ph[0, 1]), float(gh[0]), float(ph[1, 0]), float(ph[1, 1]),
                     float(gh[1]))
        self._phi = tuple(float(v) for v in phi.ravel())
        self._gam = tuple(float(v) for v in gam)
        self._l = tuple(float(v) for v in self.gain)
        self._c0 = encoder.centre_offset
        self.velocity = 0.0
        self.reset(0.0)
        self._primed = False

    def reset(self, angle: float, reference: float = 0.0, velocity: float = 0.0) -> None:
        self._th, self._om, self._d = float(angle) + self._c0, float(velocity), 0.0
        self._u = 0.0
        self.velocity = float(velocity)
        self._primed = True

    def update(self, angle: float, reference: float = 0.0) -> float:
        if not self._primed:
            self.reset(angle)
        innov = float(angle) + self._c0 - self._th
        l0, l1, l2 = self._l
        th, om, d = self._th + l0 * innov, self._om + l1 * innov, self._d + l2 * innov
        self._th, self._om, self._d = th, om, d
        p11, p12, g1, p21, p22, g2 = self._out
        u = self._u + d                                  # last voltage as the guess for this hold
        self.velocity = p21 * th + p22 * om + g2 * u
        return p11 * th + p12 * om + g1 * u

    def reconstruct(self, tau: float) -> float:
        """Angle ``tau`` after the latest sample, to first order (acceleration term ~ 1e-6 rad / T^2)."""
        return self._th + self._om * tau

    def command(self, voltage: float) -> None:
        """The voltage sent this tick: propagate the estimate to the next sample."""
        u = float(voltage)
        self._u = u
        f = self._phi
        g0, g1, _ = self._gam
        th, om, d = self._th, self._om, self._d
        self._th = f[0] * th + f[1] * om + f[2] * d + g0 * u
        self._om = f[3] * th + f[4] * om + f[5] * d + g1 * u
        self._d = d


def _build(x: SchemeInputs) -> KalmanSensing:
    cfg = x.config
    return KalmanSensing(x.period, x.plant, EncoderModel(float(x.resolution), cfg.encoder_quantiser),
                         KalmanConfig(cfg.kalman_input_noise_v, cfg.kalman_disturbance_rate_v), cfg.foh_lead)


SCHEMES = (Scheme("kalman", _build, order=60, needs=("resolution", "plant"),
                  fields=("foh_lead", "encoder_quantiser", "kalman_input_noise_v", "kalman_disturbance_rate_v"),
                  summary="steady-state Kalman filter on eq. 8, driven by the command; estimates the velocity"),)
