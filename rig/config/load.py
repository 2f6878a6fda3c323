"""Loading a rig configuration: the four files of a directory, their overrides, and the rules
between files (what no single field's declared type can say).

``load_config`` is the one way to a :class:`RigConfig`: the command line, sweeps, replays and
``RigConfig.replace`` all go through it, so a value is checked the same way wherever it came from.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from rig.config.files import ConfigFiles
from rig.config.overrides import OverrideError, apply, attribute, flatten
from rig.config.schema import DEFAULT_CONFIG_DIR, MAX_COMMAND_STEP_FRACTION, MOVED, ControlFile, EncoderConfig
from rig.config_io.plant_source import PlantSource, resolve_plant
from rig.config_io.strict_yaml import ConfigError, defaulted_fields, load_dataclass, read_text, short
from rig.drivers.profiles import DEFAULT_PROFILE, load_profile
from rig.drivers.profiles.rig_nodes.protocol import CanLayout, layout_from
from rig.plant import PendulumParams
from rig.sensing import registry as sensing_registry
from rig.sim_device.device import SimConfig


@dataclass(frozen=True)
class RigConfig:
    """Everything a run needs, resolved."""

    control: ControlFile
    plant: PendulumParams        # the model's plant, resolved (rig.config_io.plant_source)
    layout: CanLayout
    sim: SimConfig
    config_dir: Path
    files: dict[str, str]        # file name → text, as loaded (for the session record)
    hardware: str = DEFAULT_PROFILE   # device profile (rig.drivers.profiles), rig.yaml `hardware`
    encoder: EncoderConfig = field(default_factory=EncoderConfig)   # rig.yaml `encoder` (the rig's reading)
    hardware_config: Any = None       # that profile's bus description (rig_nodes: the CanLayout)
    defaults: tuple[str, ...] = ()   # "file: field" of every value not in the files (defaults used)
    # what it was loaded from, so that replace() loads again instead of editing around the rules
    origin: ConfigFiles | None = field(default=None, repr=False, compare=False)
    overrides: Mapping[str, Any] = field(default_factory=dict, repr=False, compare=False)
    gains_required: bool = field(default=True, repr=False, compare=False)
    # where an identified plant came from (rig.yaml ``plant: {from: plant.yaml}``); None: rig.yaml's own
    plant_source: PlantSource | None = None

    @property
    def rad_per_count(self) -> float:
        """Encoder resolution under the run's profile."""
        return 2.0 * math.pi / load_profile(self.hardware).counts_per_rev(self.hardware_config)

    def with_hardware(self, name: str) -> "RigConfig":
        """The same config driving profile ``name`` (``--hardware``), its file from the same directory."""
        return _with_profile(self, name, self.config_dir / "rig.yaml")

    def replace(self, hardware: str | None = None, **sections: Any) -> "RigConfig":
        """A copy with some control sections' fields replaced (CLI flags such as --duration), and
        the device profile ``hardware`` selected: loaded again from the same files with the
        changes as overrides, so every rule of a load applies (but :func:`file_check`, a rule of
        the file as written). ValueError ``section.field: problem``."""
        if hardware is not None and hardware != self.hardware:
            return self.with_hardware(hardware).replace(**sections)
        if not sections:
            return self
        if self.origin is None:
            raise ValueError("this configuration was not loaded from files: it cannot be changed")
        overrides = {**self.overrides, **flatten(sections)}
        try:
            control = _load(self.origin, apply(self.origin, overrides), self.gains_required, check_file=False).control
        except ConfigError as exc:
            raise ValueError(f"{exc.field}: {exc.problem}" if exc.field else exc.problem) from None
        except OverrideError as exc:
            raise ValueError(str(exc)) from None
        # the other parts are this config's own (a caller may have set them in code): checked again
        problem = cross_check(control, self.layout) or direction_check_limits(control) or \
            sim_check(control, self.sim)
        if problem:
            raise ValueError(f"{problem[0]}: {problem[1]}")
        return dataclasses.replace(self, control=control, overrides=overrides)

    def resolved(self) -> dict[str, Any]:
        """Plain-data view of the whole resolved configuration."""
        out = {"control": dataclasses.asdict(self.control), "plant": dataclasses.asdict(self.plant),
               "sim": dataclasses.asdict(self.sim), "can": dataclasses.asdict(self.layout.spec),
               "hardware": self.hardware, "encoder": dataclasses.asdict(self.encoder)}
        if self.plant_source is not None:      # absent for rig.yaml's own plant (as every older session)
            out["plant_source"] = self.plant_source.record()
        return out


def file_check(control: ControlFile) -> tuple[str, str] | None:
    """Rules for control.yaml as written (a shorter --duration on the command line may leave no
    steady-state window; the summary then says so)."""
    if not control.loop.settle_time < control.loop.duration:
        return "loop.settle_time", (f"{control.loop.settle_time:g} s must be shorter than loop.duration "
                                    f"{control.loop.duration:g} s (nothing would be left to measure)")
    return amplitude_check(control)


def amplitude_check(control: ControlFile) -> tuple[str, str] | None:
    """The reference must stay inside the safety stop (a file's rule, and online tuning's)."""
    if not control.trajectory.amplitude < control.safety.angle_limit:
        return "trajectory.amplitude", (f"{control.trajectory.amplitude:g} rad reaches safety.angle_limit "
                                        f"{control.safety.angle_limit:g} rad: the run would stop by design")
    return None


def direction_check_limits(control: ControlFile) -> tuple[str, str] | None:
    """The bring-up direction check moves the pendulum open-loop: inside the safety limits."""
    dc, s = control.direction_check, control.safety
    if not dc.enabled:
        return None                  # (`rig probe --direction` turns it on, and is checked then)
    if dc.amplitude > s.voltage_limit:
        return "direction_check.amplitude", (f"{dc.amplitude:g} V exceeds safety.voltage_limit "
                                             f"{s.voltage_limit:g} V")
    if not dc.max_motion < s.angle_limit:
        return "direction_check.max_motion", (f"{dc.max_motion:g} rad must be below safety.angle_limit "
                                              f"{s.angle_limit:g} rad")
    return None


def cross_check(control: ControlFile, layout: CanLayout) -> tuple[str, str] | None:
    """Ranges that depend on two sections: (field, problem), or None when all is well."""
    nyquist = 0.5 / control.loop.period
    for name, value in (("trajectory.frequency", control.trajectory.frequency),
                        ("sensing.filter_cutoff_hz", control.sensing.filter_cutoff_hz),
                        ("sensing.velocity_cutoff_hz", control.sensing.velocity_cutoff_hz)):
        if not value < nyquist:
            return name, f"{value:g} Hz must be below the Nyquist frequency {nyquist:g} Hz of loop.period"
    problem = identify_check(control)
    if problem:
        return problem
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


def identify_check(control: ControlFile) -> tuple[str, str] | None:
    """The identify section against the loop and safety sections: a band the 1 kHz samples
    resolve (its top at most half the Nyquist frequency, so each period of the fastest component
    has at least four samples) and limits inside the safety stop's."""
    ident, safety = control.identify, control.safety
    top = 0.25 / control.loop.period
    if not ident.band_hz[1] <= top:
        return "identify.band_hz", (f"its top {ident.band_hz[1]:g} Hz must be at most half the Nyquist frequency, "
                                    f"{top:g} Hz of loop.period")
    if ident.voltage_limit is not None and not ident.voltage_limit <= safety.voltage_limit:
        return "identify.voltage_limit", (f"{ident.voltage_limit:g} V exceeds safety.voltage_limit "
                                          f"{safety.voltage_limit:g} V")
    if not ident.start_amplitude <= ident.peak_voltage(safety):
        return "identify.start_amplitude", (f"{ident.start_amplitude:g} V exceeds the excitation's voltage limit "
                                            f"{ident.peak_voltage(safety):g} V")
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

    ``overrides`` (dotted path → value, rig.config.overrides) are applied to the files' YAML mappings
    before the strict loading, so they are checked exactly like the files. ``files``: the
    directory already read (a sweep reads it once and ships it to its workers).
    ``gains_required=False`` is for `rig gains` alone, which designs the gains a control.yaml
    without them needs: they load as (0, 0) and are listed in ``defaults``. Nothing runs on them.
    """
    if files is None:
        files = ConfigFiles.read(config_dir if config_dir is not None else DEFAULT_CONFIG_DIR)
    try:
        cfg = _load(files, apply(files, overrides), gains_required)
    except ConfigError as exc:
        raise attribute(exc, overrides, files.mappings) from None
    return dataclasses.replace(cfg, overrides=dict(overrides or {}))


def _load(files: ConfigFiles, data: dict[str, dict[str, Any]], gains_required: bool,
          check_file: bool = True) -> RigConfig:
    d = files.directory
    control_path = d / "control.yaml"
    texts = dict(files.texts)
    controller = data["control.yaml"].get("controller")
    design_only = not gains_required and isinstance(controller, dict) and "gains" not in controller
    if design_only:
        data["control.yaml"]["controller"] = dict(controller, gains=[0.0, 0.0])
    control = load_dataclass(ControlFile, data["control.yaml"], str(control_path))
    resolved_plant = resolve_plant(data["rig.yaml"], str(d / "rig.yaml"))
    plant = resolved_plant.params
    encoder_data = data["rig.yaml"].get("encoder", {})
    if not isinstance(encoder_data, dict):
        raise ConfigError(str(d / "rig.yaml"), "encoder", f"expected a mapping, got {short(encoder_data)}")
    encoder = load_dataclass(EncoderConfig, encoder_data, str(d / "rig.yaml"), "encoder")
    layout = layout_from(data["can.yaml"], str(d / "can.yaml"))
    sim = load_dataclass(SimConfig, data["sim.yaml"], str(d / "sim.yaml"))
    defaults = tuple(f"control.yaml: {f}" for f in defaulted_fields(control, data["control.yaml"])) + \
        tuple(f"rig.yaml: {f}" for f in resolved_plant.defaulted) + \
        tuple(f"rig.yaml: {f}" for f in defaulted_fields(encoder, encoder_data, "encoder")) + \
        tuple(f"{name}: {f}" for name, obj, section in (("can.yaml", layout.spec, data["can.yaml"]),
                                                       ("sim.yaml", sim, data["sim.yaml"]))
              for f in defaulted_fields(obj, section))
    if design_only:
        defaults += ("control.yaml: controller.gains (not set: `rig gains` designs them)",)
    options = sensing_registry.get(control.sensing.scheme).options
    if options is None or all((control.sensing.scheme, f.name) in MOVED for f in dataclasses.fields(options)):
        # no part of the run reads it (its moved options are the section's own fields)
        defaults = tuple(d for d in defaults if d != "control.yaml: sensing.options")
    problem = cross_check(control, layout) or direction_check_limits(control) or \
        (file_check(control) if check_file else None)
    if problem:
        raise ConfigError(str(control_path), *problem)
    problem = sim_check(control, sim)
    if problem:
        raise ConfigError(str(d / "sim.yaml"), *problem)
    if control.controller.friction_feedforward and plant.coulomb == 0.0:
        raise ConfigError(str(control_path), "controller.friction_feedforward",
                          "true, but the model has no Coulomb friction (rig.yaml's plant has none; point it at an "
                          "identified plant: plant: {from: plant.yaml})")
    if "hardware" not in data["rig.yaml"]:
        defaults += ("rig.yaml: hardware",)
    src = resolved_plant.source
    if src is not None and resolved_plant.relative is not None:
        texts[resolved_plant.relative] = src.text      # carried by the session (rig replay --rerun)
    cfg = RigConfig(control=control, plant=plant, layout=layout, sim=sim, config_dir=d, files=texts, encoder=encoder,
                    hardware_config=layout, defaults=defaults, origin=files, gains_required=gains_required,
                    plant_source=src)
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
        _check_mode(cfg, profile, cfg.hardware_config)
        return cfg
    path = cfg.config_dir / profile.CONFIG_FILE
    hw = cfg.layout if profile.CONFIG_FILE == "can.yaml" else profile.load_config(path)
    _check_mode(cfg, profile, hw)
    with_plant = getattr(profile, "with_plant", None)
    if with_plant is not None:       # the profile converts with the model's plant (cia402's torque mode)
        hw = with_plant(hw, cfg.plant)
    files = dict(cfg.files)
    if profile.CONFIG_FILE not in files:
        files[profile.CONFIG_FILE] = read_text(path)
    return dataclasses.replace(cfg, hardware=name, hardware_config=hw, files=files)


def _check_mode(cfg: RigConfig, profile: Any, hw: Any) -> None:
    """An identified plant is of one input (voltage or torque): the profile's must be it."""
    src = cfg.plant_source
    mode = profile.input_mode(hw)
    if src is not None and src.mode != mode:
        raise ConfigError(src.path, "mode", f"{src.mode!r}, but the profile's operation mode is {mode!r}: the "
                                            f"identified b0 and a2 are of another input")
