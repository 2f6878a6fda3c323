"""The rig's configuration: dataclasses loaded strictly from the YAML files under configs/.

``configs/control.yaml`` holds the loop, controller, sensing, trajectory and safety
sections; ``configs/rig.yaml`` the plant (Table 1); ``configs/can.yaml`` the CAN layout;
``configs/sim.yaml`` the simulated device. A directory of these four files is a complete,
self-describing rig configuration and is what a session records.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from rig.configs import CONFIG_DIR
from typing import Any, Literal

from rig.drivers.profiles import DEFAULT_PROFILE, load_profile
from rig.drivers.protocol import CanLayout, load_layout
from rig.drivers.strict_config import ConfigError, load_dataclass, read_yaml
from rig.sim_device.device import SimConfig
from rig.sim_device.plant import PendulumParams
from rig.sim_device.runner import load_params, load_sim_config

from .model import Trajectory
from .sensing import SCHEMES, SensingConfig, VelocityConfig

DEFAULT_CONFIG_DIR = CONFIG_DIR
CONFIG_FILES = ("control.yaml", "rig.yaml", "can.yaml", "sim.yaml")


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
    cpu: int | None = None           # pin the run to this CPU (None: let the OS choose)
    # python: the loop sends each SYNC on its own schedule | kernel: SocketCAN's broadcast manager
    # sends them (a 240-frame sequence, one per period) and the loop paces itself on their reception
    sync_source: Literal["python", "kernel"] = "python"

    def validate(self) -> None:
        if not 1e-5 <= self.period <= 0.1:
            raise ValueError("period: must be between 1e-5 and 0.1 s")
        if not self.duration > 0:
            raise ValueError("duration: must be positive")
        if not 0 < self.encoder_timeout < self.period:
            raise ValueError("encoder_timeout: must be positive and shorter than period")
        if not self.lockstep_timeout > 0:
            raise ValueError("lockstep_timeout: must be positive")
        if not self.startup_timeout > 0:
            raise ValueError("startup_timeout: must be positive")
        if self.max_missed_in_row < 1:
            raise ValueError("max_missed_in_row: must be at least 1")
        if not 0 <= self.settle_time:
            raise ValueError("settle_time: must not be negative")
        if not 0 <= self.spin_us <= self.period * 1e6:
            raise ValueError("spin_us: must be between 0 and the period")
        if self.overrun_budget is not None and self.overrun_budget < 0:
            raise ValueError("overrun_budget: must not be negative (null: no limit)")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError("realtime_priority: must be 0..99")
        if self.cpu is not None and self.cpu < 0:
            raise ValueError("cpu: must not be negative")
        if self.sync_source == "kernel" and self.clock == "sim":
            raise ValueError("sync_source: kernel SYNC is timed by the kernel's clock; lockstep (clock sim) "
                             "needs the loop's own SYNC (sync_source: python)")


@dataclass(frozen=True)
class ControllerConfig:
    gains: tuple[float, float] = (0.0, 0.0)   # K = (V/rad, V·s/rad) for u = −K·e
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
        for name in ("max_angle_error", "max_velocity_error", "max_feedback_voltage"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be positive")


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
        if not self.voltage_limit > 0:
            raise ValueError("voltage_limit: must be positive")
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

    def validate(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme: unknown sensing scheme {self.scheme!r} (choose from {', '.join(SCHEMES)})")
        if not self.filter_cutoff_hz > 0:
            raise ValueError("filter_cutoff_hz: must be positive")
        if not self.filter_damping > 0:
            raise ValueError("filter_damping: must be positive")
        if not 0 <= self.foh_lead <= 1:
            raise ValueError("foh_lead: must be between 0 and 1")
        if not self.velocity_cutoff_hz > 0:
            raise ValueError("velocity_cutoff_hz: must be positive")
        if not self.edge_window >= 0:
            raise ValueError("edge_window: must not be negative")
        if not self.kalman_input_noise_v > 0:
            raise ValueError("kalman_input_noise_v: must be positive")
        if not self.kalman_disturbance_rate_v >= 0:
            raise ValueError("kalman_disturbance_rate_v: must not be negative")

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
    loop: LoopConfig = field(default_factory=LoopConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sensing: SensingSection = field(default_factory=SensingSection)
    trajectory: Trajectory = field(default_factory=Trajectory)
    safety: SafetyConfig = field(default_factory=SafetyConfig)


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


def cross_check(control: ControlFile, layout: CanLayout) -> tuple[str, str] | None:
    """Ranges that depend on two sections: (field, problem), or None when all is well."""
    nyquist = 0.5 / control.loop.period
    for name, value in (("trajectory.frequency", control.trajectory.frequency),
                        ("sensing.filter_cutoff_hz", control.sensing.filter_cutoff_hz),
                        ("sensing.velocity_cutoff_hz", control.sensing.velocity_cutoff_hz)):
        if not value < nyquist:
            return name, f"{value:g} Hz must be below the Nyquist frequency {nyquist:g} Hz of loop.period"
    cmd = layout.amplifier_command
    v_max = 0x7FFF * cmd.scales[cmd.field_names.index("voltage")]
    if control.safety.voltage_limit > v_max:
        return "safety.voltage_limit", (f"{control.safety.voltage_limit:g} V exceeds the amplifier command's "
                                        f"range ±{v_max:g} V (can.yaml)")
    return None


def load_config(config_dir: Path | str | None = None) -> RigConfig:
    """Load the four config files of a directory; every error names its file and field."""
    d = Path(config_dir) if config_dir is not None else DEFAULT_CONFIG_DIR
    if not d.is_dir():
        raise ConfigError(str(d), "", "config directory not found")
    control_path = d / "control.yaml"
    control = load_dataclass(ControlFile, read_yaml(control_path), str(control_path))
    plant = load_params(d / "rig.yaml")
    layout = load_layout(d / "can.yaml")
    sim = load_sim_config(d / "sim.yaml")
    problem = cross_check(control, layout)
    if problem:
        raise ConfigError(str(control_path), *problem)
    files = {name: (d / name).read_text(encoding="utf-8") for name in CONFIG_FILES}
    cfg = RigConfig(control=control, plant=plant, layout=layout, sim=sim, config_dir=d, files=files,
                    hardware_config=layout)
    rig_path = d / "rig.yaml"
    name = read_yaml(rig_path).get("hardware", DEFAULT_PROFILE)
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
        files[profile.CONFIG_FILE] = path.read_text(encoding="utf-8")
    return dataclasses.replace(cfg, hardware=name, hardware_config=hw, files=files)
