"""Dotted-path overrides of any config field (``rig run --set``, sweep files).

An override is applied to the *raw YAML mapping* of its file before the strict dataclass
loading of rig.config.load, so a value set on the command line is checked exactly like the same
value written into the file. Which file a path refers to follows from its first part:

- ``loop.*``, ``controller.*``, ``sensing.*``, ``trajectory.*``, ``safety.*`` → control.yaml
  (e.g. ``sensing.filter_cutoff_hz``)
- ``plant.*`` → rig.yaml: the plant of the rig's model *and* of the simulator (``plant.J``);
  ``plant.from`` points the model at an identified plant.yaml (path relative to rig.yaml's
  folder), which then replaces the file's m, J and b (its Ra, Ki, Kb, g, l stay the given
  values, rig.config_io.plant_source); ``hardware`` → rig.yaml's device profile;
  ``encoder.*`` → rig.yaml's encoder section (the rig's reading of the encoder, ``encoder.direction``)
- ``sim.*`` → sim.yaml's top-level keys (``sim.faults.seed``, ``sim.nonlinear``)
- ``sim.plant.*`` → sim.yaml's ``plant:`` section: the simulated physics only, the rig's
  model stays rig.yaml's (model-mismatch studies)
- ``can.*`` → can.yaml's top-level keys (``can.encoder_counts_per_rev``)

Every path is unique: the first part is a control.yaml section, ``plant``, ``hardware``, ``encoder``, ``sim`` or ``can``,
and no name is used twice. Values are YAML scalars or lists (``yaml.safe_load`` of the text
after ``=``).
"""
from __future__ import annotations

import dataclasses
import functools
import re
from dataclasses import dataclass
from types import UnionType
from typing import Any, Iterable, Mapping, Union, get_args, get_origin, get_type_hints

import yaml

from rig.config.files import ConfigFiles, plain_copy
from rig.config.schema import MOVED, ControlFile, EncoderConfig
from rig.config_io.plant_source import GIVEN_BESIDE
from rig.config_io.strict_yaml import ConfigError, short
from rig.drivers.profiles.rig_nodes.protocol import LayoutSpec
from rig.plant import PendulumParams
from rig.sim_device.device import SimConfig


class OverrideError(ValueError):
    """A bad override; ``str()`` is ``path: problem`` (callers prefix where it came from)."""

    def __init__(self, path: str, problem: str) -> None:
        self.path, self.problem = path, problem
        super().__init__(f"{path}: {problem}" if path else problem)


@dataclass(frozen=True)
class Target:
    """Where a dotted path lands: a file and the key path inside its mapping."""

    file: str
    keys: tuple[str, ...]


PLANT_FROM = "plant.from"
# rig.yaml's plant fields an identified plant determines (the rest are the values it is given)
DETERMINED = tuple(f.name for f in dataclasses.fields(PendulumParams) if f.name not in GIVEN_BESIDE)

_OLD_PATHS = {f"sensing.options.{scheme}.{name}": f"sensing.{old}" for (scheme, name), old in MOVED.items()}

# first path part -> (file, the declared type of what it names, whether the first part is a key in the file)
_SECTIONS: dict[str, tuple[str, Any, bool]] = {
    **{name: ("control.yaml", tp, True) for name, tp in get_type_hints(ControlFile).items()},
    "plant": ("rig.yaml", PendulumParams, True), "hardware": ("rig.yaml", str, True),
    "encoder": ("rig.yaml", EncoderConfig, True),
    "sim": ("sim.yaml", SimConfig, False), "can": ("can.yaml", LayoutSpec, False)}
_hints = functools.lru_cache(maxsize=None)(get_type_hints)     # a dataclass's fields' types, Annotated stripped


def _unwrap(tp: Any) -> Any:
    """``X | None`` as X: a null-able section is a section."""
    args = [a for a in get_args(tp) if a is not type(None)]
    return args[0] if get_origin(tp) in (Union, UnionType) and len(args) == 1 else tp


def resolve_path(path: str, mappings: Mapping[str, Mapping[str, Any]] | None = None) -> Target:
    """The file and key path a dotted path names; OverrideError if no config field has it.

    Paths are checked against the fields the config types declare (so a field left out of a file,
    e.g. ``loop.overrun_budget``, can still be set); below a free-form mapping (``can.frames``)
    the key must exist in the file's ``mappings``.
    """
    if path == PLANT_FROM:
        return Target("rig.yaml", ("plant", "from"))
    parts = _OLD_PATHS.get(path, path).split(".")       # a moved option: where the section holds it
    if not all(parts):
        raise OverrideError(path, "expected a dotted config path such as sensing.filter_cutoff_hz")
    if parts[0] not in _SECTIONS:
        raise OverrideError(path, f"unknown config section {parts[0]!r} (choose from {', '.join(_SECTIONS)})")
    file, tp, head_is_key = _SECTIONS[parts[0]]
    raw: Any = (mappings or {}).get(file)
    raw = raw.get(parts[0]) if head_is_key and isinstance(raw, Mapping) else raw
    for i, key in enumerate(parts[1:], 1):
        walked, tp = ".".join(parts[:i]), _unwrap(tp)
        if dataclasses.is_dataclass(tp):
            fields = [f.name for f in dataclasses.fields(tp)]
            if key not in fields:
                raise OverrideError(path, f"unknown field {key!r} of {walked} (expected one of: {', '.join(fields)})")
            tp = _hints(tp)[key]
        elif get_origin(tp) is dict:
            if not isinstance(raw, Mapping) or key not in raw:
                have = ", ".join(map(str, raw)) if isinstance(raw, Mapping) else "none"
                raise OverrideError(path, f"{walked} has no entry {key!r} in {file} (has: {have})")
            tp = get_args(tp)[1]
        else:
            raise OverrideError(path, f"{walked} is a value, not a section")
        raw = raw.get(key) if isinstance(raw, Mapping) else None
    leaf = _unwrap(tp)
    if dataclasses.is_dataclass(leaf) or get_origin(leaf) is dict:
        example = dataclasses.fields(leaf)[0].name if dataclasses.is_dataclass(leaf) else "…"
        raise OverrideError(path, f"is a section; set one of its fields (e.g. {path}.{example})")
    return Target(file, tuple(parts if head_is_key else parts[1:]))


def parse_value(text: str, path: str = "") -> Any:
    """A YAML scalar or list (``yaml.safe_load``); mappings and broken YAML are OverrideErrors."""
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise OverrideError(path, f"value {text!r} is not valid YAML ({getattr(exc, 'problem', None) or exc})") \
            from None
    value = exponent_floats(value)
    check_value(value, path)
    return value


_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def exponent_floats(value: Any) -> Any:
    """``5e-3`` as the number it looks like: YAML 1.1 (PyYAML) reads it as a string without a dot."""
    if isinstance(value, str) and _EXPONENT.fullmatch(value):
        return float(value)
    if isinstance(value, list):
        return [exponent_floats(v) for v in value]
    return value


def check_value(value: Any, path: str = "") -> None:
    if isinstance(value, dict) or (isinstance(value, list) and any(isinstance(v, (dict, list)) for v in value)):
        raise OverrideError(path, f"value must be a YAML scalar or a list of scalars, got {value!r}")


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"sensing.filter_cutoff_hz=100"`` → ``("sensing.filter_cutoff_hz", 100)``."""
    path, sep, value = text.partition("=")
    path = path.strip()
    if not sep:
        raise OverrideError(path, "expected PATH=VALUE, e.g. sensing.filter_cutoff_hz=100")
    return path, parse_value(value.strip(), path)


def parse_assignments(items: Iterable[str]) -> dict[str, Any]:
    """Repeated ``--set`` arguments, in order (a later one for the same path wins); paths checked."""
    out: dict[str, Any] = {}
    for item in items:
        path, value = parse_assignment(item)
        resolve_path(path)
        out.pop(path, None)
        out[path] = value
    return out


def flatten(sections: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """``{"loop": {"clock": "sim"}}`` → ``{"loop.clock": "sim"}`` (control-section overrides)."""
    return {f"{s}.{k}": v for s, fields in sections.items() for k, v in fields.items()}


def move_options(control: dict[str, Any], source: str) -> None:
    """control.yaml's moved options (``sensing.options.edge.window`` ...) to the keys the loaded
    section holds them under (``sensing.edge_window``, rig.config.schema.MOVED): old and new files
    load alike, and so do the sessions of either. Both names set differently is an error."""
    sensing = control.get("sensing")
    options = sensing.get("options") if isinstance(sensing, dict) else None
    if not isinstance(options, dict):
        return
    for (scheme, name), old in MOVED.items():
        entry = options.get(scheme)
        if isinstance(entry, dict) and name in entry:
            value = entry.pop(name)
            if old in sensing and sensing[old] != value:
                raise ConfigError(source, f"sensing.options.{scheme}.{name}",
                                  f"{short(value)}, but its old name sensing.{old} says {short(sensing[old])}: set one")
            sensing[old] = value
            if not entry:
                del options[scheme]
    if not options:
        del sensing["options"]


def apply(files: ConfigFiles, overrides: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    """Fresh copies of the files' mappings (moved options in place) with ``overrides`` (dotted
    path → value) applied; an override of a moved option sets it under the name the file's is."""
    out = files.copies()
    move_options(out["control.yaml"], files.source("control.yaml"))
    for path, value in (overrides or {}).items():
        check_value(value, path)
        target = resolve_path(path, files.mappings)
        node = out[target.file]
        for key in target.keys[:-1]:
            child = node.get(key)
            if not isinstance(child, dict):
                child = node[key] = {}
            node = child
        node[target.keys[-1]] = plain_copy(value)
        if path == PLANT_FROM:          # the identified plant determines these (plant_source)
            for key in DETERMINED:
                node.pop(key, None)
    return out


def attribute(exc: ConfigError, overrides: Mapping[str, Any] | None,
              mappings: Mapping[str, Mapping[str, Any]] | None = None) -> ConfigError:
    """A ConfigError caused by an override, re-worded to name the override (else unchanged)."""
    for path, value in (overrides or {}).items():
        try:
            target = resolve_path(path, mappings)
        except OverrideError:
            continue
        field = ".".join(target.keys)
        if (exc.source.endswith(target.file) and exc.field in (field, path)) or exc.field == path:
            return ConfigError(f"override {path}={yaml.safe_dump(value, default_flow_style=True).strip()}"
                               .removesuffix("\n..."), "", f"{exc.problem} ({target.file}: {exc.field})")
    return exc


__all__ = ["OverrideError", "Target", "apply", "attribute", "flatten", "parse_assignment",
           "parse_assignments", "parse_value", "resolve_path"]
