"""The declared types of control.yaml: what each field may hold, as dataclasses.

``configs/control.yaml`` holds the loop, controller, sensing, trajectory and safety
sections; ``configs/rig.yaml`` the plant (Table 1, rig.plant); ``configs/can.yaml`` the CAN layout
(rig.drivers.profiles.rig_nodes.protocol); ``configs/sim.yaml`` the simulated device
(rig.sim_device). Each field's range is declared beside it (``Annotated[float, Field(...)]``,
checked by pydantic at load); ``__post_init__`` holds the rules between fields of one section.
rig.config.load reads the files and checks the rules between files.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field

from rig.configs import CONFIG_DIR
from rig.control.model import Trajectory
from rig.sensing import SensingConfig, VelocityConfig, registry as sensing_registry
from rig.sensing.schemes.edge import Window
from rig.sensing.schemes.kalman import DisturbanceRate, InputNoise

DEFAULT_CONFIG_DIR = CONFIG_DIR

# Bounds that keep a run finite and its arrays allocatable: every tick's record is preallocated
# (14 columns, 105 B/tick), so a duration is bounded in ticks, not seconds.
MAX_TICKS = 3_600_000            # 1 h at 1 kHz: 380 MB of tick records
MAX_WAIT_S = 600.0               # longest start-up / lockstep wait a run may be told to sit through
MIN_CUTOFF_HZ = 0.01             # below this the Tustin designs lose every digit (tan(pi f T) ~ 0)
# The amplifier command's resolution (can.yaml scale, V/bit) must be finer than this fraction of
# safety.voltage_limit, else feedback rounds to nothing (1 mV/bit is 1e-4 of 10 V).
MAX_COMMAND_STEP_FRACTION = 0.01
SLICE_MIN_US, SLICE_MAX_US = 100.0, 100_000.0   # the custom EEVDF slices Linux accepts (0.1 ms .. 100 ms)

# sensing.options.<scheme>.<name> -> the old sensing.* key it moved from (both are read)
MOVED = {("kalman", "input_noise_v"): "kalman_input_noise_v",
         ("kalman", "disturbance_rate_v"): "kalman_disturbance_rate_v",
         ("edge", "window"): "edge_window"}

Gain = Annotated[float, Field(ge=0, le=1e6)]              # V/rad or V·s/rad: more is no gain a 12 V amplifier uses
BrysonMax = Annotated[float, Field(ge=1e-9, le=1e3)]      # Bryson weights 1/max² stay finite
Cutoff = Annotated[float, Field(ge=MIN_CUTOFF_HZ)]        # Hz
# a registered scheme's name (the registry's ValueError lists the choices)
SchemeName = Annotated[str, AfterValidator(lambda name: sensing_registry.get(name).name)]


@dataclass(frozen=True)
class LoopConfig:
    period: Annotated[float, Field(ge=1e-5, le=0.1)] = 0.001      # s, the 1 kHz tick
    duration: Annotated[float, Field(gt=0)] = 10.0                 # s of control
    clock: Literal["real", "sim"] = "real"
    encoder_timeout: Annotated[float, Field(gt=0)] = 0.0006  # s to wait after SYNC for the encoder's answer (real clock)
    lockstep_timeout: Annotated[float, Field(gt=0, le=MAX_WAIT_S)] = 2.0  # s of wall time to wait for an answer in lockstep
    startup_timeout: Annotated[float, Field(gt=0, le=MAX_WAIT_S)] = 2.0   # s to wait for the nodes' boot-up after NMT reset
    max_missed_in_row: Annotated[int, Field(ge=1)] = 10  # consecutive ticks without an encoder sample before a safe stop
    settle_time: Annotated[float, Field(ge=0)] = 2.0     # s skipped before the steady-state window
    spin_us: Annotated[float, Field(ge=0)] = 200.0       # final part of each wait spent spinning instead of sleeping
    overrun_budget: Annotated[int, Field(ge=0)] | None = None  # overruns (command after the next tick's start) tolerated; None: no limit
    realtime_priority: Annotated[int, Field(ge=0, le=99)] = 0  # SCHED_FIFO priority for the run (0: normal scheduling)
    # the loop thread's EEVDF time slice (Linux >= 6.12, unprivileged): 0 (the kernel's) or the range Linux accepts
    slice_us: Annotated[float, Field(ge=0, le=SLICE_MAX_US)] = 100.0
    # pin the loop to this CPU; auto: the one with the fewest device IRQs, real clock only, the
    # session writer kept off it (rig/control/realtime.py: loop_cpu); None: let the OS choose
    cpu: int | Literal["auto"] | None = None
    # python: the loop sends each SYNC on its own schedule | kernel: SocketCAN's broadcast manager
    # sends them (a 240-frame sequence, one per period) and the loop paces itself on their reception
    sync_source: Literal["python", "kernel"] = "python"

    def __post_init__(self) -> None:
        """The rules between fields (each field's own range is declared above)."""
        if not self.duration / self.period <= MAX_TICKS:
            raise ValueError(f"duration: {self.duration:g} s is {self.duration / self.period:.3g} ticks of "
                             f"loop.period; at most {MAX_TICKS} (tick records are preallocated, 105 B each)")
        if not self.encoder_timeout < self.period:
            raise ValueError("encoder_timeout: must be shorter than period")
        if not self.settle_time <= MAX_TICKS * self.period:
            raise ValueError(f"settle_time: must be in [0, {MAX_TICKS * self.period:g}] s")
        if not self.spin_us <= self.period * 1e6:
            raise ValueError("spin_us: must be between 0 and the period")
        if 0 < self.slice_us < SLICE_MIN_US:
            raise ValueError(f"slice_us: must be 0 (the kernel's slice) or {SLICE_MIN_US:g}..{SLICE_MAX_US:g} µs "
                             "(the range Linux accepts)")
        if isinstance(self.cpu, int):
            ncpu = os.cpu_count() or 1
            if not 0 <= self.cpu < ncpu:
                raise ValueError(f"cpu: {self.cpu} is not a CPU of this machine (0..{ncpu - 1}, auto or null)")
        if self.sync_source == "kernel" and self.clock == "sim":
            raise ValueError("sync_source: kernel SYNC is timed by the kernel's clock; lockstep (clock sim) "
                             "needs the loop's own SYNC (sync_source: python)")


@dataclass(frozen=True)
class ControllerConfig:
    gains: tuple[Gain, Gain]                  # K = (V/rad, V·s/rad) for u = −K·e; required (`rig gains`)
    feedforward: bool = True
    feedback: bool = True
    feedforward_at: Literal["sample", "mid"] = "mid"   # evaluate V_d at the tick or mid-hold
    # add c·sign(θ̇_d)/b0 to eq. 9: the model's Coulomb friction (an identified plant's c) cancelled
    friction_feedforward: bool = False
    # LQR weights used by `rig gains` (Bryson's rule: 1/max²)
    max_angle_error: BrysonMax = 0.003
    max_velocity_error: BrysonMax = 0.3
    max_feedback_voltage: BrysonMax = 3.0


@dataclass(frozen=True)
class SafetyConfig:
    voltage_limit: Annotated[float, Field(gt=0, le=1000)] = 10.0      # V, the rig never commands more
    angle_limit: Annotated[float, Field(gt=0, le=math.pi)] = 0.5      # rad, abort and disable past it
    applied_tolerance: Annotated[float, Field(gt=0, le=5)] = 0.05     # V: the drive's reported applied value may differ this much
    applied_mismatch_ticks: Annotated[int, Field(ge=1, le=10_000)] = 10  # ticks in a row beyond the tolerance before a safe stop
    drive_silent_ticks: Annotated[int, Field(ge=1, le=10_000)] = 20   # ticks without a drive status before a safe stop


@dataclass(frozen=True)
class SensingSection:
    scheme: SchemeName = "foh"
    filter_cutoff_hz: Cutoff = 200.0
    filter_damping: Annotated[float, Field(ge=0.05, le=10)] = 0.7071
    foh_lead: Annotated[float, Field(ge=0, le=1)] = 0.5
    velocity_cutoff_hz: Cutoff = 40.0
    filter_input: Literal["angle", "error"] = "error"
    velocity_source: Literal["angle", "error"] = "error"
    encoder_quantiser: Literal["floor", "round"] = "floor"
    # options.edge.window and options.kalman.* (MOVED), held under their old names: a file may
    # write either (rig.config.overrides.move_options), old configs and sessions read the same
    edge_window: Window = 20.0
    kalman_input_noise_v: InputNoise = 0.1
    kalman_disturbance_rate_v: DisturbanceRate = 1.0
    # scheme name -> that scheme's own tunables (a scheme that declares an options dataclass,
    # rig.sensing.base.Scheme); one file may hold the options of several schemes
    options: dict[str, dict[str, Any]] | None = None

    def __post_init__(self) -> None:
        """Each scheme's options must be its own."""
        sensing_registry.check_options(self.options)
        for (scheme, name), old in MOVED.items():
            if name in ((self.options or {}).get(scheme) or {}):
                raise ValueError(f"options.{scheme}.{name}: a loaded section holds it as {old} "
                                 f"(rig.config.overrides.move_options)")

    def scheme_options(self) -> Any:
        """The scheme's options object (None for a scheme without options), moved options
        included wherever the file set them."""
        spec = sensing_registry.get(self.scheme)
        options = sensing_registry.load_options(spec, self.options)
        moved = {name: getattr(self, old) for (scheme, name), old in MOVED.items() if scheme == spec.name}
        return dataclasses.replace(options, **moved) if moved else options

    def sensing_config(self) -> SensingConfig:
        return SensingConfig(filter_cutoff_hz=self.filter_cutoff_hz, filter_damping=self.filter_damping,
                             foh_lead=self.foh_lead, filter_input=self.filter_input,
                             encoder_quantiser=self.encoder_quantiser, edge_window=self.edge_window,
                             kalman_input_noise_v=self.kalman_input_noise_v,
                             kalman_disturbance_rate_v=self.kalman_disturbance_rate_v)

    def velocity_config(self) -> VelocityConfig:
        return VelocityConfig(cutoff_hz=self.velocity_cutoff_hz, source=self.velocity_source)


Hz = Annotated[float, Field(gt=0, le=1e5)]


@dataclass(frozen=True)
class IdentifyConfig:
    """The excitation of ``rig identify`` (rig.commands.identify): its band and the limits its
    adaptive amplitude keeps to, inside the safety section's so that an identification never
    reaches a safety stop by design. The rules against other sections: rig.config.load.identify_check."""

    band_hz: tuple[Hz, Hz] = (0.2, 3.0)        # [lo, hi] Hz: around the ~1.1 Hz resonance
    # peak command, V; None: safety.voltage_limit (which it may not exceed)
    voltage_limit: Annotated[float, Field(gt=0, le=1000)] | None = None
    # the motion stays below this share of safety.angle_limit (one encoder count of it in reserve)
    angle_margin: Annotated[float, Field(gt=0, lt=1)] = 0.6
    # the motion is large enough at this many counts (or half the window, if more)
    min_counts: Annotated[float, Field(gt=0, le=1e9)] = 50.0
    start_amplitude: Annotated[float, Field(gt=0, le=1000)] = 0.2   # V: the first trial's peak command

    def __post_init__(self) -> None:
        """The band must rise."""
        lo, hi = self.band_hz
        if not lo < hi:
            raise ValueError(f"band_hz: [{lo:g}, {hi:g}] Hz must rise (lo < hi)")

    def peak_voltage(self, safety: SafetyConfig) -> float:
        """The excitation's voltage limit: its own, else the safety section's."""
        return safety.voltage_limit if self.voltage_limit is None else self.voltage_limit


@dataclass(frozen=True)
class EncoderConfig:
    """rig.yaml's ``encoder:`` section: how the rig reads the encoder, for every profile.

    θ = direction × signed(count − zero) × 2π / counts_per_rev, positive in the direction a
    positive voltage turns the pendulum (eq. 8's sign). Motor wiring and encoder mounting are
    arbitrary on a bench, so the sign is the user's to set (the bring-up direction check says
    which); no device object is applied for it (a CiA 406 encoder's code-sequence bit is only
    reported: reversing it on the device is how a lab reverses an encoder)."""

    direction: Annotated[int, Field(strict=True)] = 1     # 1 | -1 (an integer: not true, not 1.0)

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"direction: must be 1 or -1, got {self.direction}")


@dataclass(frozen=True)
class DirectionCheckConfig:
    """control.yaml's ``direction_check:`` section: the bring-up check of the encoder's direction
    against the drive's (rig/control/direction.py), before the first control tick.

    With the pendulum still, an open-loop doublet (+amplitude for ``pulse``, then −amplitude for
    ``pulse``: it ends near rest) while the encoder is watched; the sign of the first excursion of
    ``excursion_counts`` within ``window`` of the pulse's start decides. Absent from a file, the
    check is off: sessions recorded before it rerun as they ran (configs/control.yaml turns it on)."""

    enabled: bool = False
    amplitude: Annotated[float, Field(gt=0, le=100)] = 2.0        # V of the doublet (inside safety.voltage_limit)
    pulse: Annotated[float, Field(gt=0, le=1.0)] = 0.04           # s of each half of the doublet
    max_motion: Annotated[float, Field(gt=0, le=math.pi)] = 0.1   # rad the check may move the pendulum (< angle_limit)
    excursion_counts: Annotated[int, Field(ge=1, le=1000)] = 3    # counts of the first excursion that decides
    window: Annotated[float, Field(gt=0, le=1.0)] = 0.1           # s after the pulse's start to see it
    still_time: Annotated[float, Field(gt=0, le=60)] = 0.5        # s the reading must stay still before and after
    still_counts: Annotated[int, Field(ge=0, le=100)] = 1         # counts it may wander and still be still
    settle_timeout: Annotated[float, Field(gt=0, le=MAX_WAIT_S)] = 10.0   # s to wait for still, before and after

    def __post_init__(self) -> None:
        if not self.window >= self.pulse:
            raise ValueError(f"window: {self.window:g} s must cover the +V half of the doublet (pulse {self.pulse:g} s)")
        if not self.still_time < self.settle_timeout:
            raise ValueError(f"still_time: {self.still_time:g} s must be shorter than settle_timeout "
                             f"{self.settle_timeout:g} s")


@dataclass(frozen=True)
class ControlFile:
    """Every section is required (a missing ``controller:`` must not become K = (0, 0)), but
    ``direction_check``, which files written before it lack (it is then off), and ``identify``,
    which only ``rig identify`` reads: older control files and sessions still load."""

    loop: LoopConfig
    controller: ControllerConfig
    sensing: SensingSection
    trajectory: Trajectory
    safety: SafetyConfig
    direction_check: DirectionCheckConfig = dataclasses.field(default_factory=DirectionCheckConfig)
    identify: IdentifyConfig = IdentifyConfig()
