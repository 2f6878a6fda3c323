"""The model's plant, resolved from rig.yaml: the one place it is decided (issue 25).

rig.yaml's ``plant:`` section either writes the physical set in place (Table 1 by default) or
points at an identified plant: ``plant: {from: plant.yaml}``, the path relative to rig.yaml,
the file ``rig identify --out DIR`` writes. Everything model-based reads the result as
``RigConfig.plant`` (feed-forward, gains, stability check, kalman, the simulator's default
physics) and cia402's torque conversion reads its motor constants through the same function, so
no consumer can take a different plant.

An identified plant is its four combinations a1, a2, b0, c (and its ``mode``). They are
represented as the :class:`PendulumParams` that has exactly these combinations, given the two
values identification cannot fix (``given``): Ra and Ki from plant.yaml's *derived* set when
``rig identify --given`` was used, else from rig.yaml beside ``from:`` (or Table 1's, named as
defaults). Then

* voltage mode: J = Ki/(Ra·b0); torque mode (u the torque, b0 = 1/J): J = 1/b0;
* b = a2·J − Kb·Ki/Ra, so the model's damping (b + Kb·Ki/Ra)/J is a2. In torque mode the command
  is a V-equivalent whose back-EMF term the cia402 profile took out again during the
  identification, with the constants plant.yaml's ``conversion:`` records: b = a2·J − that term
  (the bearing's own), and the model's damping follows the constants the profile converts with now;
  without the record, the given values are taken to be those constants;
* m = 2·a1·J/(g·l) with rig.yaml's (or Table 1's) g and l (only m·g·l enters any equation);
* coulomb = c·J (N·m), Kb = Ki unless rig.yaml sets Kb.

Imports only rig.plant and the strict loader: the rig, ``sim-device`` and the drivers all use it.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field

from rig.config_io.strict_yaml import ConfigError, defaulted_fields, load_dataclass, parse_mapping, \
    read_text, short
from rig.plant import MotorConstant, PendulumParams, Resistance

__all__ = ["GIVEN_BESIDE", "PlantSource", "ResolvedPlant", "RigFile", "resolve_plant", "plant_file_path"]

FROM = "from"
# what rig.yaml may write beside ``from:``: the values identification cannot fix
GIVEN_BESIDE = ("Ra", "Ki", "Kb", "g", "l")
# a PendulumParams field the derivation computes -> the identified value it comes from
_DERIVED_FROM = {"J": "b0", "b": "a2", "m": "a1", "coulomb": "coulomb"}


@dataclass(frozen=True)
class RigFile:
    """rig.yaml's top level. ``plant`` is resolved by resolve_plant (its keys in place, or ``from:``);
    ``hardware`` is checked where the profile is chosen (its default,
    rig.drivers.profiles.DEFAULT_PROFILE, is the drivers' to say)."""

    plant: dict[str, Any]
    hardware: str = ""
    # the rig's reading of the encoder (rig.config.schema.EncoderConfig, loaded by rig.config.load);
    # the simulator never reads it, its mounting is sim.yaml's encoder_mounting
    encoder: dict[str, Any] | None = None


@dataclass(frozen=True)
class Identified:
    """plant.yaml's ``identified:``: the combinations of eq. 8 with Coulomb friction."""

    a1: Annotated[float, Field(gt=0.0, le=1e6)]        # 1/s²: m g l / (2J)
    a2: Annotated[float, Field(ge=0.0, le=1e5)]        # 1/s: (b + Kb Ki/Ra)/J (b/J in torque mode)
    b0: Annotated[float, Field(gt=0.0, le=1e8)]        # rad/(V s²), or rad/(N m s²) in torque mode
    coulomb: Annotated[float, Field(ge=0.0, le=1e5)]   # rad/s²: c = friction torque / J


@dataclass(frozen=True)
class Derived:
    """plant.yaml's ``derived:``: the physical set from the given datasheet values (not measured)."""

    J: float
    b: float
    ml: float
    friction_torque: float
    Ki: float | None = None
    Kb: float | None = None
    Ra: float | None = None
    g: float | None = None
    note: str = ""


@dataclass(frozen=True)
class Conversion:
    """plant.yaml's ``conversion:`` (torque mode): the motor constants the profile converted the
    V-equivalent command with, τ = Ki·(V − Kb·ω̂)/Ra; its back-EMF term is inside the identified a2."""

    Ki: MotorConstant
    Kb: MotorConstant
    Ra: Resistance


@dataclass(frozen=True)
class PlantFile:
    """plant.yaml as ``rig identify`` writes it; only ``identified`` and ``mode`` are the model,
    the rest documents the identification (and must be of its kind)."""

    identified: Identified
    mode: Literal["voltage", "torque"]
    stderr: dict[str, float] | None = None
    units: dict[str, str] | None = None
    fit_percent: float | None = None
    initial_state: dict[str, float] | None = None
    samples: dict[str, float] | None = None
    bootstrap: dict[str, int] | None = None
    excitation: dict[str, Any] | None = None
    conversion: Conversion | None = None
    derived: Derived | None = None


@dataclass(frozen=True)
class PlantSource:
    """Where the model's plant came from, for the session record and the reports."""

    written: str                     # as rig.yaml (or --set plant.from) wrote it
    path: str                        # the file read
    sha256: str                      # of its bytes
    text: str                        # its content
    mode: str                        # its input mode (voltage | torque)
    identified: dict[str, float]     # a1, a2, b0, coulomb
    given: dict[str, float]          # Ra, Ki, Kb, g, l the representation took
    given_from: dict[str, str]       # each given value's origin: plant.yaml derived | rig.yaml | default

    def record(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def summary(self) -> str:
        """One line: the file, its hash, the identified values."""
        ident = ", ".join(f"{k}={v:.6g}" for k, v in self.identified.items())
        return f"{self.path} (sha256 {self.sha256[:12]}, {self.mode} mode): {ident}"


@dataclass(frozen=True)
class ResolvedPlant:
    params: PendulumParams
    source: PlantSource | None = None
    defaulted: tuple[str, ...] = ()          # "plant.X" fields that took their defaults
    relative: str | None = None   # the file's path relative to rig.yaml's folder, if inside it


def plant_file_path(written: str, rig_yaml: str) -> Path:
    """The plant file ``from:`` names: relative to rig.yaml's folder unless absolute."""
    p = Path(written).expanduser()
    return p if p.is_absolute() else Path(rig_yaml).parent / p


def resolve_plant(data: dict[str, Any], source: str, mode: str | None = None) -> ResolvedPlant:
    """rig.yaml's mapping ``data`` (read from ``source``) → the model's plant.

    ``mode``: the profile's input (voltage | torque) when known; a plant.yaml of the other mode
    is refused. Every problem is one ConfigError naming the file (rig.yaml or plant.yaml) and field.
    """
    section = load_dataclass(RigFile, data, source).plant
    if FROM not in section:
        if "coulomb" in section:
            raise ConfigError(source, "plant.coulomb", "the model's friction comes from an identified plant only "
                                                       "(plant: {from: plant.yaml}); the simulator's is sim.yaml's "
                                                       "plant.coulomb")
        params = load_dataclass(PendulumParams, section, source, "plant")
        return ResolvedPlant(params, None, tuple(f for f in defaulted_fields(params, section, "plant")
                                                 if f != "plant.coulomb"))
    return _from_file(section, source, mode)


def _from_file(section: dict[str, Any], source: str, mode: str | None) -> ResolvedPlant:
    written = section[FROM]
    if not isinstance(written, str) or not written.strip():
        raise ConfigError(source, "plant.from", f"expected the path of a plant.yaml, got {short(written)}")
    for key in section:
        if key != FROM and key not in GIVEN_BESIDE:
            what = f"set by {written} (the identified plant)" if key in _DERIVED_FROM \
                else "unknown key (not a field of this section)"
            raise ConfigError(source, f"plant.{key}", f"{what}; beside plant.from only {', '.join(GIVEN_BESIDE)} "
                                                      "may be given")
    path = plant_file_path(written, source)
    where = str(path)
    raw = read_text(path)
    pf = load_dataclass(PlantFile, parse_mapping(raw, where), where)
    if mode is not None and pf.mode != mode:
        raise ConfigError(where, "mode", f"{pf.mode!r}, but the profile's operation mode is {mode!r}: the "
                                         f"identified b0 and a2 are of another input")
    beside = {k: section[k] for k in GIVEN_BESIDE if k in section}
    checked = load_dataclass(PendulumParams, beside, source, "plant")      # ranges of the given values
    defaults = PendulumParams()
    given: dict[str, float] = {}
    origin: dict[str, str] = {}
    d = pf.derived
    for name in GIVEN_BESIDE:
        from_file = getattr(d, name, None) if d is not None and pf.mode == "voltage" and name != "g" else None
        if from_file is not None and name in beside and beside[name] != from_file:
            raise ConfigError(source, f"plant.{name}", f"{short(beside[name])}, but {written}'s derived set "
                                                       f"(from rig identify --given) says {from_file:g}: set one")
        if from_file is not None:
            given[name], origin[name] = float(from_file), "plant.yaml derived"   # not its path: a rerun reads a copy
        elif name in beside:
            given[name], origin[name] = float(getattr(checked, name)), "rig.yaml"
        elif name == "Kb":
            given[name], origin[name] = given["Ki"], "= Ki"
        else:
            given[name], origin[name] = float(getattr(defaults, name)), "default (Table 1)"
    ident = pf.identified
    Ra, Ki, Kb, g, l = (given[k] for k in GIVEN_BESIDE)
    J = Ki / (Ra * ident.b0) if pf.mode == "voltage" else 1.0 / ident.b0
    conv = pf.conversion if pf.mode == "torque" else None
    # the back-EMF share of the identified a2: the motor's (voltage mode) or the one the profile
    # took out during the identification (torque mode, with the constants it converted with)
    back_emf = Kb * Ki / Ra if conv is None else conv.Kb * conv.Ki / conv.Ra
    b = ident.a2 * J - back_emf
    if not b >= 0.0:
        raise ConfigError(where, "identified.a2", f"{ident.a2:g} 1/s is below the back-emf damping Kb·Ki/(Ra·J) = "
                                                  f"{back_emf / J:g} 1/s of Ra={Ra:g}, Ki={Ki:g}, Kb={Kb:g} "
                                                  f"({origin['Ra']}): no viscous friction b >= 0 gives it; check "
                                                  f"the given Ra and Ki")
    values = {"m": 2.0 * ident.a1 * J / (g * l), "l": l, "g": g, "J": J, "Ra": Ra, "Kb": Kb, "Ki": Ki, "b": b,
              "coulomb": ident.coulomb * J}
    for k, v in values.items():
        if not math.isfinite(v):
            raise ConfigError(where, f"identified.{_DERIVED_FROM.get(k, 'b0')}", f"gives a non-finite {k}")
    try:       # J first: a wrong b0 puts every derived value out of range, and b0 is the cause
        load_dataclass(PendulumParams, {"J": J}, where, "plant")
        params = load_dataclass(PendulumParams, values, where, "plant")
    except ConfigError as exc:
        name = exc.field.removeprefix("plant.")
        raise ConfigError(where, f"identified.{_DERIVED_FROM.get(name, 'b0')}",
                          f"gives {name} = {values.get(name, float('nan')):g}, out of range "
                          f"({exc.problem.split(', got')[0]}) with "
                          f"{', '.join(f'{k}={given[k]:g}' for k in ('Ra', 'Ki'))}") from None
    rel: str | None = None
    try:
        rel = path.resolve().relative_to(Path(source).resolve().parent).as_posix()
    except ValueError:
        rel = None
    src = PlantSource(written=written, path=str(path.resolve()), sha256=hashlib.sha256(raw.encode("utf-8")).hexdigest(),
                      text=raw, mode=pf.mode, identified=dataclasses.asdict(ident), given=given, given_from=origin)
    defaulted = tuple(f"plant.{k}" for k, o in origin.items() if o.startswith("default"))
    return ResolvedPlant(params, src, defaulted, rel)
