"""What every sensing scheme shares: the tunables it may read, the protocols the loop calls, and
the declaration (:class:`Scheme`) by which a scheme module registers itself (rig.sensing.registry).

Kept free of numpy and scipy: listing the schemes (``--sensing`` choices, config checks) imports
this module and the scheme modules, never their numerics.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Literal, NamedTuple, Protocol, Sequence, runtime_checkable

if TYPE_CHECKING:
    from rig.plant import PendulumParams

Placement = Literal["angle", "error"]
Quantiser = Literal["floor", "round"]
# A polynomial in z, highest power first (numpy.polymul's convention)
Polynomial = Sequence[float]


@dataclass(frozen=True)
class SensingConfig:
    """Tunables of the sensing stage.

    ``filter_cutoff_hz = 200``: the filter sits inside the feedback loop, so its phase lag at
    the loop's ~17 Hz gain crossover comes straight off the phase margin: 200 Hz costs 6 deg
    of the unfiltered 46 deg (100 Hz: 14, 50 Hz: 28; 25 Hz makes the loop unstable - see
    rig/analysis/margins.py).  It still rolls off at -40 dB/decade above 200 Hz (a zero at
    Nyquist), rounding the 0.09 deg count steps and the FOH's extrapolated jumps over ~1 ms.
    ``filter_damping = 0.7071``: Butterworth, maximally flat pass band, no overshoot peak.
    ``foh_lead = 0.5``: the command computed this tick is applied over the next hold
    interval, so evaluating the extrapolation at its centre best matches what the plant sees
    on average (0 = sample instant = ZOH value, 1 = predict the next sample); the ``edge``
    and ``kalman`` estimators use the same lead.
    ``filter_input = "error"``: filter reference - angle, so the filter's lag does not act on
    the known reference (``angle``, the paper's placement, lags the 2 Hz motion by
    ~2 zeta f/fc: 0.057 rad at 50 Hz, a 5.7 % peak-to-peak error by construction).
    ``encoder_quantiser``: the encoder's count convention (``edge``/``kalman`` need it).
    ``kalman_*``: the noise model of the ``kalman`` scheme (rig.sensing.schemes.kalman.KalmanConfig).
    ``edge_window``: how far back (periods) the ``edge`` scheme fits crossings (at least 3).
    """

    filter_cutoff_hz: float = 200.0
    filter_damping: float = 0.7071
    foh_lead: float = 0.5
    filter_input: Placement = "error"
    encoder_quantiser: Quantiser = "floor"
    kalman_input_noise_v: float = 0.1
    kalman_disturbance_rate_v: float = 1.0
    edge_window: float = 20.0


@runtime_checkable
class Sensing(Protocol):
    """One sensing scheme: one encoder sample in per tick, one sensed angle out."""

    name: str

    def reset(self, angle: float, reference: float = 0.0) -> None:
        """Start from rest at ``angle`` (filters at steady state, FOH previous sample = angle)."""
        ...

    def update(self, angle: float, reference: float = 0.0) -> float:
        """Consume this tick's sample, return the sensed angle for this tick.

        ``reference``: the reference angle at the output instant; only an error-placed
        filter uses it.
        """
        ...


@runtime_checkable
class StateSensing(Sensing, Protocol):
    """A model-based scheme: it estimates the velocity too and must be told the command."""

    velocity: float

    def command(self, voltage: float) -> None:
        """The voltage sent this tick (after the clamp)."""
        ...


class ObserverModel(NamedTuple):
    """The coefficients of a linear observer scheme (``Scheme.observer``), as it uses them: state
    x = (θ̂, ω̂, d̂) before a sample; update x⁺ = x + gain·(θ - θ̂); output (angle and velocity at the
    lead instant) ``output`` = (p11, p12, g1, p21, p22, g2) on (θ̂⁺, ω̂⁺, last command + d̂⁺);
    propagation x' = phi·x⁺ + gam·V (``phi`` row-major 3×3)."""

    gain: tuple[float, float, float]
    output: tuple[float, float, float, float, float, float]
    phi: tuple[float, ...]
    gam: tuple[float, float, float]


@dataclass(frozen=True)
class SchemeInputs:
    """What a scheme's factory is given: the loop period, the ``sensing`` tunables, what the rig
    knows of its encoder and plant, and the scheme's own options (``sensing.options``, loaded
    into its ``Scheme.options`` dataclass; None when it declares none)."""

    period: float
    config: SensingConfig
    resolution: float | None = None          # rad per count
    plant: "PendulumParams | None" = None    # eq. 8's parameters (rig.yaml)
    options: Any = None


@dataclass(frozen=True)
class Scheme:
    """A sensing scheme as its module declares it (``SCHEMES = (Scheme(...), ...)``).

    ``fields``: the control.yaml ``sensing.*`` fields its factory reads (beside ``scheme``);
    the rig asks this instead of the scheme's name (which schemes have a low-pass to tune, which
    estimate the velocity themselves).  ``needs``: inputs it cannot run without (``resolution``,
    ``plant``); a missing one is refused by name before the factory runs.  ``order``: position in
    the scheme list (``--sensing all``, the study tables); the paper's four come first.
    ``options``: a dataclass of the scheme's own tunables, loaded strictly from control.yaml's
    ``sensing.options`` mapping (defaults when absent), or None.  ``loop_stage``: its part
    S(z) = num/den of the linear sampled loop model (rig/analysis/margins.py) from the period,
    tunables and its options, or None when the scheme is not linear time-invariant.  How the
    stability model (rig/analysis/margins.py) treats a scheme without a stage: ``observer``, its
    built Sensing object is a linear observer whose :class:`ObserverModel` (``loop_model()``) the
    margin model turns into the loop's controller (kalman); ``checked_as``, the name of the scheme
    whose loop stands for this one's (edge: zoh, its estimate lies in the sample's count cell).
    Neither: no stability model (the loop cannot be checked).
    """

    name: str
    build: Callable[[SchemeInputs], Sensing]
    fields: tuple[str, ...] = ()
    needs: tuple[Literal["resolution", "plant"], ...] = ()
    order: int = 1000
    paper: bool = False
    options: type | None = None
    loop_stage: Callable[[float, SensingConfig, Any], tuple[Polynomial, Polynomial]] | None = None
    observer: bool = False
    checked_as: str | None = None
    summary: str = ""

    def uses(self, field: str) -> bool:
        return field in self.fields

