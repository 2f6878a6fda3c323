"""The rig's configuration: dataclasses loaded strictly from the YAML files under configs/.

``configs/control.yaml`` holds the loop, controller, sensing, trajectory and safety
sections; ``configs/rig.yaml`` the plant (Table 1); ``configs/can.yaml`` the CAN layout;
``configs/sim.yaml`` the simulated device. A directory of these four files is a complete,
self-describing rig configuration and is what a session records.
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

from rig.configs import CONFIG_DIR
from typing import Any, Literal, Mapping

from rig.drivers.profiles import DEFAULT_PROFILE, load_profile
from rig.drivers.protocol import CanLayout, layout_from
from rig.drivers.strict_config import ConfigError, defaulted_fields, load_dataclass, read_text
from rig.sim_device.device import SimConfig
from rig.drivers.rig_file import params_from
from rig.plant import PendulumParams

from .model import Trajectory
from .overrides import CONFIG_FILES, ConfigFiles, attribute
from .sensing import SensingConfig, VelocityConfig, registry as sensing_registry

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


@dataclass(frozen=True)
class LoopConfig:
    period: float = 0.001            # s, the 1 kHz tick
    duration: float = 10.0           # s of control
    clock: Literal["real", "sim"] = "real"
    encoder_timeout: float = 0.0006  # s to wait after SYNC for the encoder's answer (real clock)
    lockstep_timeout: float = 2.0    # s of wall time to wait for an answer in lockstep
    startup_timeout: float = 2.0     # s to wait for the nodes' boot-up after NMT reset communication
    max_missed_in_row: int = 10      # consecutive ticks without an encoder sample before a safe stop
    settle_time: float = 2.0         # s skipped before the steady-state window
    spin_us: float = 200.0           # final part of each wait spent spinning instead of sleeping
    overrun_budget: int | None = None  # overruns (command after the next tick's start) tolerated; None: no limit
    realtime_priority: int = 0       # SCHED_FIFO priority for the run (0: normal scheduling)
    slice_us: float = 100.0          # the loop thread's EEVDF time slice (Linux >= 6.12, unprivileged); 0: the kernel's
    # pin the loop to this CPU; auto: the one with the fewest device IRQs, real clock only, the
    # session writer kept off it (rig/realtime.py: loop_cpu); None: let the OS choose
    cpu: int | Literal["auto"] | None = None
    # python: the loop sends each SYNC on its own schedule | kernel: SocketCAN's broadcast manager
    # sends them (a 240-frame sequence, one per period) and the loop paces itself on their reception
    sync_source: Literal["python", "kernel"] = "python"

    def validate(self) -> None:
        if not 1e-5 <= self.period <= 0.1:
            raise ValueError("period: must be between 1e-5 and 0.1 s")
        if not self.duration > 0:
            raise ValueError("duration: must be positive")
        if not self.duration / self.period <= MAX_TICKS:
            raise ValueError(f"duration: {self.duration:g} s is {self.duration / self.period:.3g} ticks of "
                             f"loop.period; at most {MAX_TICKS} (tick records are preallocated, 105 B each)")
        if not 0 < self.encoder_timeout < self.period:
            raise ValueError("encoder_timeout: must be positive and shorter than period")
        if not 0 < self.lockstep_timeout <= MAX_WAIT_S:
            raise ValueError(f"lockstep_timeout: must be in (0, {MAX_WAIT_S:g}] s")
        if not 0 < self.startup_timeout <= MAX_WAIT_S:
            raise ValueError(f"startup_timeout: must be in (0, {MAX_WAIT_S:g}] s")
        if self.max_missed_in_row < 1:
            raise ValueError("max_missed_in_row: must be at least 1")
        if not 0 <= self.settle_time <= MAX_TICKS * self.period:
            raise ValueError(f"settle_time: must be in [0, {MAX_TICKS * self.period:g}] s")
        if not 0 <= self.spin_us <= self.period * 1e6:
            raise ValueError("spin_us: must be between 0 and the period")
        if self.overrun_budget is not None and self.overrun_budget < 0:
            raise ValueError("overrun_budget: must not be negative (null: no limit)")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError("realtime_priority: must be 0..99")
        if not (self.slice_us == 0 or SLICE_MIN_US <= self.slice_us <= SLICE_MAX_US):
            raise ValueError(f"slice_us: must be 0 (the kernel's slice) or {SLICE_MIN_US:g}..{SLICE_MAX_US:g} µs "
                             "(the range Linux accepts)")
        if self.cpu is not None and self.cpu != "auto":
            ncpu = os.cpu_count() or 1
            if not 0 <= self.cpu < ncpu:
                raise ValueError(f"cpu: {self.cpu} is not a CPU of this machine (0..{ncpu - 1}, auto or null)")
        if self.sync_source == "kernel" and self.clock == "sim":
            raise ValueError("sync_source: kernel SYNC is timed by the kernel's clock; lockstep (clock sim) "
                             "needs the loop's own SYNC (sync_source: python)")


@dataclass(frozen=True)
class ControllerConfig:
    gains: tuple[float, float]                # K = (V/rad, V·s/rad) for u = −K·e; required (`rig gains`)
    feedforward: bool = True
    feedback: bool = True
    feedforward_at: Literal["sample", "mid"] = "mid"   # evaluate V_d at the tick or mid-hold
    # LQR weights used by `rig gains` (Bryson's rule: 1/max²)
    max_angle_error: float = 0.003
    max_velocity_error: float = 0.3
    max_feedback_voltage: float = 3.0

    def validate(self) -> None:
        if any(k < 0 for k in self.gains):
            raise ValueError("gains: must not be negative")
        if any(k > 1e6 for k in self.gains):
            raise ValueError("gains: more than 1e6 V per rad (or V s/rad) is no gain a 12 V amplifier can use")
        for name in ("max_angle_error", "max_velocity_error", "max_feedback_voltage"):
            if not 1e-9 <= getattr(self, name) <= 1e3:        # Bryson weights 1/max^2 stay finite
                raise ValueError(f"{name}: must be in [1e-9, 1e3]")


@dataclass(frozen=True)
class SafetyConfig:
    voltage_limit: float = 10.0      # V, the rig never commands more
    angle_limit: float = 0.5         # rad, abort and disable past it
    applied_tolerance: float = 0.05  # V: the drive's reported applied value may differ this much
    applied_mismatch_ticks: int = 10  # ticks in a row beyond the tolerance before a safe stop
    drive_silent_ticks: int = 20     # ticks without a drive status before a safe stop

    def validate(self) -> None:
        if not 0 < self.applied_tolerance <= 5.0:
            raise ValueError("applied_tolerance: must be in (0, 5] V")
        if not 1 <= self.applied_mismatch_ticks <= 10_000:
            raise ValueError("applied_mismatch_ticks: must be 1..10000")
        if not 1 <= self.drive_silent_ticks <= 10_000:
            raise ValueError("drive_silent_ticks: must be 1..10000")
        if not 0 < self.voltage_limit <= 1000:
            raise ValueError("voltage_limit: must be in (0, 1000] V")
        if not 0 < self.angle_limit <= math.pi:
            raise ValueError("angle_limit: must be in (0, pi] rad")


@dataclass(frozen=True)
class SensingSection:
    scheme: str = "foh"
    filter_cutoff_hz: float = 200.0
    filter_damping: float = 0.7071
    foh_lead: float = 0.5
    velocity_cutoff_hz: float = 40.0
    filter_input: Literal["angle", "error"] = "error"
    velocity_source: Literal["angle", "error"] = "error"
    encoder_quantiser: Literal["floor", "round"] = "floor"
    edge_window: float = 20.0
    kalman_input_noise_v: float = 0.1
    kalman_disturbance_rate_v: float = 1.0
    # scheme name -> that scheme's own tunables (a scheme that declares an options dataclass,
    # rig.sensing.base.Scheme); one file may hold the options of several schemes
    options: dict[str, dict[str, Any]] | None = None

    def validate(self) -> None:
        try:
            sensing_registry.get(self.scheme)
        except ValueError as exc:
            raise ValueError(f"scheme: {exc}") from None
        sensing_registry.check_options(self.options)
        if not self.filter_cutoff_hz >= MIN_CUTOFF_HZ:
            raise ValueError(f"filter_cutoff_hz: must be at least {MIN_CUTOFF_HZ:g} Hz")
        if not 0.05 <= self.filter_damping <= 10:
            raise ValueError("filter_damping: must be in [0.05, 10]")
        if not 0 <= self.foh_lead <= 1:
            raise ValueError("foh_lead: must be between 0 and 1")
        if not self.velocity_cutoff_hz >= MIN_CUTOFF_HZ:
            raise ValueError(f"velocity_cutoff_hz: must be at least {MIN_CUTOFF_HZ:g} Hz")
        if not 0 <= self.edge_window <= 1000:
            raise ValueError("edge_window: must be in [0, 1000] periods")
        if not 0 < self.kalman_input_noise_v <= 1000:
            raise ValueError("kalman_input_noise_v: must be in (0, 1000] V")
        if not 0 <= self.kalman_disturbance_rate_v <= 1000:
            raise ValueError("kalman_disturbance_rate_v: must be in [0, 1000] V/sqrt(s)")

    def scheme_options(self) -> Any:
        """The scheme's options object (None for a scheme without options)."""
        return sensing_registry.load_options(sensing_registry.get(self.scheme), self.options)

    def sensing_config(self) -> SensingConfig:
        return SensingConfig(filter_cutoff_hz=self.filter_cutoff_hz, filter_damping=self.filter_damping,
                             foh_lead=self.foh_lead, filter_input=self.filter_input,
                             encoder_quantiser=self.encoder_quantiser, edge_window=self.edge_window,
                             kalman_input_noise_v=self.kalman_input_noise_v,
                             kalman_disturbance_rate_v=self.kalman_disturbance_rate_v)

    def velocity_config(self) -> VelocityConfig:
        return VelocityConfig(cutoff_hz=self.velocity_cutoff_hz, source=self.velocity_source)


@dataclass(frozen=True)
class ControlFile:
    """Every section is required: a missing ``controller:`` must not become K = (0, 0)."""

    loop: LoopConfig
    controller: ControllerConfig
    sensing: SensingSection
    trajectory: Trajectory
    safety: SafetyConfig


@dataclass(frozen=True)
class RigConfig:
    """Everything a run needs, resolved."""

    control: ControlFile
    plant: PendulumParams
    layout: CanLayout
    sim: SimConfig
    config_dir: Path
    files: dict[str, str]        # file name → text, as loaded (for the session record)
    hardware: str = DEFAULT_PROFILE   # device profile (rig.drivers.profiles), rig.yaml `hardware`
    hardware_config: Any = None       # that profile's bus description (rig_nodes: the CanLayout)
    defaults: tuple[str, ...] = ()   # "file: field" of every value not in the files (defaults used)

    @property
    def rad_per_count(self) -> float:
        """Encoder resolution under the run's profile."""
        return 2.0 * math.pi / load_profile(self.hardware).counts_per_rev(self.hardware_config)

    def with_hardware(self, name: str) -> "RigConfig":
        """The same config driving profile ``name`` (``--hardware``), its file from the same directory."""
        return _with_profile(self, name, self.config_dir / "rig.yaml")

    def replace(self, hardware: str | None = None, **sections: Any) -> "RigConfig":
        """A copy with some control sections or their fields replaced (CLI overrides), and the
        device profile ``hardware`` selected."""
        if hardware is not None and hardware != self.hardware:
            return self.with_hardware(hardware).replace(**sections)
        control = self.control
        for section, changes in sections.items():
            control = dataclasses.replace(control, **{section: dataclasses.replace(getattr(control, section),
                                                                                   **changes)})
            for name, value in changes.items():
                if isinstance(value, float) and not math.isfinite(value):
                    raise ValueError(f"{section}.{name}: must be a finite number")
            # re-validate the changed section the same way a file would be
            getattr(control, section).validate()
        problem = cross_check(control, self.layout)
        if problem:
            raise ValueError(problem[0] + ": " + problem[1])
        return dataclasses.replace(self, control=control)

    def resolved(self) -> dict[str, Any]:
        """Plain-data view of the whole resolved configuration."""
        return {"control": dataclasses.asdict(self.control), "plant": dataclasses.asdict(self.plant),
                "sim": dataclasses.asdict(self.sim), "can": dataclasses.asdict(self.layout.spec),
                "hardware": self.hardware}


def file_check(control: ControlFile) -> tuple[str, str] | None:
    """Rules for control.yaml as written (a shorter --duration on the command line may leave no
    steady-state window; the summary then says so)."""
    if not control.loop.settle_time < control.loop.duration:
        return "loop.settle_time", (f"{control.loop.settle_time:g} s must be shorter than loop.duration "
                                    f"{control.loop.duration:g} s (nothing would be left to measure)")
    if not control.trajectory.amplitude < control.safety.angle_limit:
        return "trajectory.amplitude", (f"{control.trajectory.amplitude:g} rad reaches safety.angle_limit "
                                        f"{control.safety.angle_limit:g} rad: the run would stop by design")
    return None


def cross_check(control: ControlFile, layout: CanLayout) -> tuple[str, str] | None:
    """Ranges that depend on two sections: (field, problem), or None when all is well."""
    nyquist = 0.5 / control.loop.period
    for name, value in (("trajectory.frequency", control.trajectory.frequency),
                        ("sensing.filter_cutoff_hz", control.sensing.filter_cutoff_hz),
                        ("sensing.velocity_cutoff_hz", control.sensing.velocity_cutoff_hz)):
        if not value < nyquist:
            return name, f"{value:g} Hz must be below the Nyquist frequency {nyquist:g} Hz of loop.period"
    cmd = layout.amplifier_command
    step = cmd.scales[cmd.field_names.index("voltage")]
    v_max = 0x7FFF * step
    if control.safety.voltage_limit > v_max:
        return "safety.voltage_limit", (f"{control.safety.voltage_limit:g} V exceeds the amplifier command's "
                                        f"range ±{v_max:g} V (can.yaml)")
    if step > MAX_COMMAND_STEP_FRACTION * control.safety.voltage_limit:
        return "safety.voltage_limit", (f"the amplifier command's resolution {step:g} V/bit (can.yaml "
                                        f"amplifier_command.voltage scale) is coarser than "
                                        f"{MAX_COMMAND_STEP_FRACTION:g} of the {control.safety.voltage_limit:g} V "
                                        f"limit: commands would round to a few steps")
    return None


def sim_check(control: ControlFile, sim: SimConfig) -> tuple[str, str] | None:
    """sim.yaml against control.yaml: the encoder convention the estimators assume, and an
    amplifier rail that can give what the rig may command."""
    if sim.quantiser != control.sensing.encoder_quantiser:
        return "quantiser", (f"{sim.quantiser!r} disagrees with control.yaml sensing.encoder_quantiser "
                             f"{control.sensing.encoder_quantiser!r} (the edge/kalman estimators assume it)")
    if sim.voltage_limit < control.safety.voltage_limit:
        return "voltage_limit", (f"the {sim.voltage_limit:g} V amplifier rail is below control.yaml "
                                 f"safety.voltage_limit {control.safety.voltage_limit:g} V: the amplifier would "
                                 f"clip commands the rig counts as applied")
    return None


def load_config(config_dir: Path | str | None = None, overrides: Mapping[str, Any] | None = None, *,
                gains_required: bool = True, files: ConfigFiles | None = None) -> RigConfig:
    """Load the four config files of a directory; every error names its file and field.

    ``overrides`` (dotted path → value, rig.overrides) are applied to the files' YAML mappings
    before the strict loading, so they are checked exactly like the files. ``files``: the
    directory already read (a sweep reads it once and ships it to its workers).
    ``gains_required=False`` is for `rig gains` alone, which designs the gains a control.yaml
    without them needs: they load as (0, 0) and are listed in ``defaults``. Nothing runs on them.
    """
    if files is None:
        files = ConfigFiles.read(config_dir if config_dir is not None else DEFAULT_CONFIG_DIR)
    try:
        return _load(files, files.resolved(overrides), gains_required)
    except ConfigError as exc:
        raise attribute(exc, overrides, files.mappings) from None


def _load(files: ConfigFiles, data: dict[str, dict[str, Any]], gains_required: bool) -> RigConfig:
    d = files.directory
    control_path = d / "control.yaml"
    texts = dict(files.texts)
    controller = data["control.yaml"].get("controller")
    design_only = not gains_required and isinstance(controller, dict) and "gains" not in controller
    if design_only:
        data["control.yaml"]["controller"] = dict(controller, gains=[0.0, 0.0])
    control = load_dataclass(ControlFile, data["control.yaml"], str(control_path))
    plant = params_from(data["rig.yaml"], str(d / "rig.yaml"))
    layout = layout_from(data["can.yaml"], str(d / "can.yaml"))
    sim = load_dataclass(SimConfig, data["sim.yaml"], str(d / "sim.yaml"))
    defaults = tuple(f"{name}: {f}" for name, cls, section in (
        ("control.yaml", ControlFile, data["control.yaml"]), ("rig.yaml", PendulumParams, data["rig.yaml"]["plant"]),
        ("can.yaml", type(layout.spec), data["can.yaml"]), ("sim.yaml", SimConfig, data["sim.yaml"]))
        for f in defaulted_fields(cls, section, "plant" if name == "rig.yaml" else ""))
    if design_only:
        defaults += ("control.yaml: controller.gains (not set: `rig gains` designs them)",)
    if sensing_registry.get(control.sensing.scheme).options is None:     # a value no part of the run reads
        defaults = tuple(d for d in defaults if d != "control.yaml: sensing.options")
    problem = cross_check(control, layout) or file_check(control)
    if problem:
        raise ConfigError(str(control_path), *problem)
    problem = sim_check(control, sim)
    if problem:
        raise ConfigError(str(d / "sim.yaml"), *problem)
    if "hardware" not in data["rig.yaml"]:
        defaults += ("rig.yaml: hardware",)
    cfg = RigConfig(control=control, plant=plant, layout=layout, sim=sim, config_dir=d, files=texts,
                    hardware_config=layout, defaults=defaults)
    rig_path = d / "rig.yaml"
    name = data["rig.yaml"].get("hardware", DEFAULT_PROFILE)
    return _with_profile(cfg, name, rig_path, "hardware")


def _with_profile(cfg: RigConfig, name: Any, source: Path, field_name: str = "") -> RigConfig:
    """Select profile ``name`` and load its config file from the config directory."""
    try:
        profile = load_profile(name)
    except ValueError as exc:
        if field_name:
            raise ConfigError(str(source), field_name, str(exc)) from None
        raise
    if name == cfg.hardware and cfg.hardware_config is not None:
        return cfg
    path = cfg.config_dir / profile.CONFIG_FILE
    hw = cfg.layout if profile.CONFIG_FILE == "can.yaml" else profile.load_config(path)
    files = dict(cfg.files)
    if profile.CONFIG_FILE not in files:
        files[profile.CONFIG_FILE] = read_text(path)
    return dataclasses.replace(cfg, hardware=name, hardware_config=hw, files=files)


def stability_problem(cfg: RigConfig) -> tuple[str, str] | None:
    """(field, problem) if the whole sampled closed loop (rig.study.margins' model: gains, period,
    low-pass, differentiator, FOH lead, one-tick hold; kalman: its observer; edge: the ZOH loop it
    is checked as) has a pole on or outside the unit circle."""
    from .study.margins import closed_loop_poles
    poles = closed_loop_poles(cfg)
    if poles is None:
        return None
    worst = poles[int((abs(poles)).argmax())]
    r = abs(worst)
    if math.isfinite(r) and r < 1.0:
        return None
    c = cfg.control
    sc = c.sensing
    uses = sensing_registry.get(sc.scheme).uses
    as_zoh = sc.scheme == "edge"          # rig.study.margins: edge is checked as its ZOH loop
    scheme = f"{sc.scheme}, checked as its zoh loop" if as_zoh else sc.scheme
    parts = [scheme, f"K = [{c.controller.gains[0]:g}, {c.controller.gains[1]:g}]", f"T = {c.loop.period * 1e3:g} ms"]
    if uses("filter_cutoff_hz"):
        parts.append(f"filter_cutoff_hz {sc.filter_cutoff_hz:g}")
    for name in ("kalman_input_noise_v", "kalman_disturbance_rate_v", "velocity_cutoff_hz"):
        if uses(name):
            parts.append(f"{name} {getattr(sc, name):g}")
    if uses("foh_lead") and not as_zoh:
        parts.append(f"foh_lead {sc.foh_lead:g}")
    return "controller.gains", (f"the sampled closed loop is unstable: pole at |z| = {r:.4f} >= 1 "
                                f"({', '.join(parts)}); --allow-unstable runs it anyway")
