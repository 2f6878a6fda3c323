"""``kalman``: a model-based observer (beyond the paper).

A steady-state Kalman filter on the ZOH-discretised plant of eq. 8, driven by the voltage
actually commanded (the loop calls ``command``), measuring the count cell centre with the
uniform quantisation variance Delta^2/12.  It estimates the angle *and* the velocity, so the
loop uses its velocity instead of the dirty derivative.  A third state, an input-voltage
disturbance modelled as a random walk, absorbs model error (friction, parameter error) without
a bias.  It outputs its estimate ``lead`` of a period after the sample, like the FOH.  The
design runs at construction, in plain floats like the per-tick work (no LAPACK: its results
differ between CPUs, and a rerun must give the same bits on any machine).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated

from pydantic import Field

from rig.config_io.strict_yaml import revalidate

from rig.plant import zoh_transition

from rig.sensing.base import ObserverModel, Scheme, SchemeInputs
from rig.sensing.encoder import EncoderModel, check_lead

if TYPE_CHECKING:
    import numpy as np

    from rig.plant import PendulumParams

__all__ = ["KalmanConfig", "KalmanSensing", "SCHEMES"]


InputNoise = Annotated[float, Field(gt=0, le=1000)]        # V
DisturbanceRate = Annotated[float, Field(ge=0, le=1000)]   # V/sqrt(s)


@dataclass(frozen=True)
class KalmanConfig:
    """Noise model of the ``kalman`` scheme: its options (control.yaml ``sensing.options.kalman``).

    ``input_noise_v``: white voltage noise per sample standing for unmodelled torque (cogging,
    friction ripple, amplifier error).  ``disturbance_rate_v``: how fast (V per sqrt(s)) the
    slowly varying input disturbance (Coulomb friction, parameter error times V_d) may drift.
    """

    input_noise_v: InputNoise = 0.1
    disturbance_rate_v: DisturbanceRate = 1.0


def _zoh_model(params: PendulumParams, dt: float) -> tuple[list[list[float]], list[float]]:
    """(Phi, Gamma) of eq. 8 under a held voltage for ``dt``: the plant's closed form (exact)."""
    p11, p12, p21, p22, g1, g2 = zoh_transition(params.stiffness, params.damping, params.gain, dt)
    return [[p11, p12], [p21, p22]], [g1, g2]


Matrix = list[list[float]]


def _dot(row: list[float], col: list[float]) -> float:
    # left to right, not sum(): Python 3.12's sum() of floats compensates its rounding, and the
    # design must have the same bits on every Python as on every CPU
    acc = 0.0
    for x, y in zip(row, col):
        acc += x * y
    return acc


def _mul(a: Matrix, b: Matrix) -> Matrix:
    cols = list(zip(*b))
    return [[_dot(r, c) for c in cols] for r in a]


def _t(a: Matrix) -> Matrix:
    return [list(r) for r in zip(*a)]


def _add(a: Matrix, b: Matrix) -> Matrix:
    return [[x + y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]


def _solve(a: Matrix, b: Matrix) -> Matrix:
    """a⁻¹ b by Gauss-Jordan elimination with partial pivoting."""
    n = len(a)
    m = [list(ra) + list(rb) for ra, rb in zip(a, b)]
    for col in range(n):
        piv = max(range(col, n), key=lambda r: abs(m[r][col]))
        if m[piv][col] == 0.0:
            raise ValueError("kalman design: singular matrix in the Riccati iteration")
        m[col], m[piv] = m[piv], m[col]
        inv = 1.0 / m[col][col]
        m[col] = [v * inv for v in m[col]]
        for r in range(n):
            if r != col and m[r][col] != 0.0:
                f = m[r][col]
                m[r] = [v - f * w for v, w in zip(m[r], m[col])]
    return [row[n:] for row in m]


def solve_dare(a: Matrix, g: Matrix, q: Matrix, iterations: int = 100) -> Matrix:
    """X = aᵀ X (I + g X)⁻¹ a + q (with g = b r⁻¹ bᵀ: scipy's solve_discrete_are(a, b, q, r)), by
    the structure-preserving doubling algorithm (Chu, Fan & Lin 2005; quadratic convergence).

    Plain floats in a fixed order: the design, and so every tick of a kalman run, has the same
    bits on every machine. scipy's LAPACK-based solver does not: its kernels differ between
    CPUs, and a session recorded on one would not rerun identically on another."""
    n = len(a)
    eye = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    ak, gk, hk = a, g, q
    for _ in range(iterations):
        w = _add(eye, _mul(gk, hk))
        wa = _solve(w, ak)                                   # W⁻¹ A
        wg = _solve(w, _mul(gk, _t(ak)))                     # W⁻¹ G Aᵀ
        h_next = _add(hk, _mul(_t(ak), _mul(hk, wa)))        # H + Aᵀ H W⁻¹ A
        gk = _add(gk, _mul(ak, wg))                          # G + A W⁻¹ G Aᵀ
        ak = _mul(ak, wa)                                    # A W⁻¹ A
        done = h_next == hk
        hk = h_next
        if done or max(abs(v) for row in ak for v in row) == 0.0:
            break
    else:
        raise ValueError("kalman design: the Riccati iteration did not converge")
    return [[0.5 * (hk[i][j] + hk[j][i]) for j in range(n)] for i in range(n)]


class KalmanSensing:
    """Steady-state Kalman filter on x = (theta, omega, d): plant of eq. 8 with input V + d.

    Each tick: ``update(sample)`` corrects the prediction with the count cell centre and returns
    the angle predicted ``lead`` of a period ahead; ``velocity`` is the matching velocity;
    ``command(v)`` then propagates the state over the period with the voltage sent.
    """

    name = "kalman"

    def __init__(self, period: float, params: PendulumParams, encoder: EncoderModel,
                 cfg: KalmanConfig = KalmanConfig(), lead: float = 0.5) -> None:
        import numpy as np                # lazy: listing the schemes must not pay numpy's import

        cfg = revalidate(cfg, "sensing", "kalman")
        self.period = float(period)
        self.encoder, self.cfg, self.lead = encoder, cfg, check_lead(lead)
        ((f11, f12), (f21, f22)), (g1, g2) = _zoh_model(params, self.period)
        phi = [[f11, f12, g1], [f21, f22, g2], [0.0, 0.0, 1.0]]   # d acts like the input voltage
        gam = [g1, g2, 0.0]
        sq = cfg.input_noise_v ** 2
        q = [[sq * gi * gj for gj in gam] for gi in gam]
        q[2][2] += cfg.disturbance_rate_v ** 2 * self.period
        for i in range(3):
            q[i][i] += 1e-18                                      # keep the Riccati equation definite
        r = encoder.resolution ** 2 / 12.0                        # uniform quantisation noise
        g = [[1.0 / r if i == j == 0 else 0.0 for j in range(3)] for i in range(3)]   # cᵀ r⁻¹ c, c = (1, 0, 0)
        p = solve_dare(_t(phi), g, q)                             # prior covariance
        den = p[0][0] + r
        self._l = (p[0][0] / den, p[1][0] / den, p[2][0] / den)   # measurement update x += L*(y - theta)
        self.gain = np.array(self._l)
        self.phi, self.gam = np.array(phi), np.array(gam)
        ph, gh = _zoh_model(params, self.lead * self.period)     # to the output instant
        self._out = (ph[0][0], ph[0][1], gh[0], ph[1][0], ph[1][1], gh[1])
        self._phi = tuple(v for row in phi for v in row)
        self._gam = tuple(gam)
        self._c0 = encoder.centre_offset
        self.velocity = 0.0
        self.reset(0.0)
        self._primed = False

    def loop_model(self) -> ObserverModel:
        """The coefficients this observer runs on, for the loop's stability model (rig.analysis.margins)."""
        return ObserverModel(gain=self._l, output=self._out, phi=self._phi, gam=self._gam)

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


SCHEMES = (Scheme("kalman", _build, order=60, needs=("resolution", "plant"), observer=True, options=KalmanConfig,
                  fields=("foh_lead", "encoder_quantiser", "kalman_input_noise_v", "kalman_disturbance_rate_v"),
                  summary="steady-state Kalman filter on eq. 8, driven by the command; estimates the velocity"),)
