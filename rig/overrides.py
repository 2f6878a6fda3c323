"""Dotted-path overrides of any config field (``rig run --set``, sweep files).

An override is applied to the *raw YAML mapping* of its file before the strict dataclass
loading of rig.config, so a value set on the command line is checked exactly like the same
value written into the file. Which file a path refers to follows from its first part:

- ``loop.*``, ``controller.*``, ``sensing.*``, ``trajectory.*``, ``safety.*`` → control.yaml
  (e.g. ``sensing.filter_cutoff_hz``)
- ``plant.*`` → rig.yaml: the plant of the rig's model *and* of the simulator (``plant.J``);
  ``hardware`` → rig.yaml's device profile
- ``sim.*`` → sim.yaml's top-level keys (``sim.faults.seed``, ``sim.nonlinear``)
- ``sim.plant.*`` → sim.yaml's ``plant:`` section: the simulated physics only, the rig's
  model stays rig.yaml's (model-mismatch studies)
- ``can.*`` → can.yaml's top-level keys (``can.encoder_counts_per_rev``)

Every path is unique: the first part is a control.yaml section, ``plant``, ``hardware``, ``sim`` or ``can``,
and no name is used twice. Values are YAML scalars or lists (``yaml.safe_load`` of the text
after ``=``).
"""
from __future__ import annotations

import contextlib
import dataclasses
import functools
import re
import tempfile
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import yaml

from rig.drivers.strict_config import ConfigError, parse_mapping, read_text

CONFIG_FILES = ("control.yaml", "rig.yaml", "can.yaml", "sim.yaml")
EXTRA_FILES_MAX_BYTES = 16 * 1024 * 1024   # what a config directory may carry beside the four


class OverrideError(ValueError):
    """A bad override; ``str()`` is ``path: problem`` (callers prefix where it came from)."""

    def __init__(self, path: str, problem: str) -> None:
        self.path, self.problem = path, problem
        super().__init__(f"{path}: {problem}" if path else problem)


@dataclass(frozen=True)
class Target:
    """Where a dotted path lands: a file, the key path inside its mapping, the field's type."""

    file: str
    keys: tuple[str, ...]
    type: Any


@functools.lru_cache(maxsize=None)
def _schemas() -> dict[str, tuple[str, Any, bool]]:
    """First path part → (file, schema type, whether the first part is a key in the file)."""
    from rig.config import ControlFile
    from rig.drivers.protocol import LayoutSpec
    from rig.sim_device.device import SimConfig
    from rig.plant import PendulumParams

    out: dict[str, tuple[str, Any, bool]] = {
        f.name: ("control.yaml", typing.get_type_hints(ControlFile)[f.name], True)
        for f in dataclasses.fields(ControlFile)}
    out["plant"] = ("rig.yaml", PendulumParams, True)
    out["hardware"] = ("rig.yaml", str, True)           # the device profile (rig.drivers.profiles)
    out["sim"] = ("sim.yaml", SimConfig, False)
    out["can"] = ("can.yaml", LayoutSpec, False)
    return out


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _unwrap(tp: Any) -> Any:
    """``X | None`` → X (a null-able section is still a section)."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def resolve_path(path: str, mappings: Mapping[str, Mapping[str, Any]] | None = None) -> Target:
    """The file and key path a dotted path names; OverrideError if no config field has it.

    Paths are checked against the config dataclasses (so a field left out of a file, e.g.
    ``loop.overrun_budget``, can still be set); below a free-form mapping (``can.frames``)
    the key must exist in the file's ``mappings``.
    """
    schemas = _schemas()
    parts = path.split(".")
    if not path or any(not p for p in parts):
        raise OverrideError(path, "expected a dotted config path such as sensing.filter_cutoff_hz")
    head = parts[0]
    if head not in schemas:
        raise OverrideError(path, f"unknown config section {head!r} (choose from {', '.join(schemas)})")
    file, tp, head_is_key = schemas[head]
    keys = tuple(parts if head_is_key else parts[1:])
    if not keys:
        raise OverrideError(path, f"name a field of {file} (e.g. {head}.{_first_field(tp)})")
    walked = head if not head_is_key else ""
    raw: Any = mappings.get(file) if mappings is not None else None
    if head_is_key:
        tp = _Section(head, tp)
    for key in keys:
        tp = _unwrap(tp)
        here = f"{walked}.{key}" if walked else key
        if isinstance(tp, _Section):
            tp = tp.type
        elif dataclasses.is_dataclass(tp):
            hints = _hints(tp)
            names = [f.name for f in dataclasses.fields(tp) if f.init]
            if key not in names:
                raise OverrideError(path, f"unknown field {key!r} of {walked or file} "
                                          f"(expected one of: {', '.join(names)})")
            tp = hints[key]
        elif typing.get_origin(tp) is dict:
            if not isinstance(raw, Mapping) or key not in raw:
                have = ", ".join(map(str, raw)) if isinstance(raw, Mapping) else "none"
                raise OverrideError(path, f"{walked} has no entry {key!r} in {file} (has: {have})")
            tp = typing.get_args(tp)[1]
        else:
            raise OverrideError(path, f"{walked} is a value, not a section")
        raw = raw.get(key) if isinstance(raw, Mapping) else None
        walked = here
    leaf = _unwrap(tp)
    if dataclasses.is_dataclass(leaf) or typing.get_origin(leaf) is dict:
        raise OverrideError(path, f"is a section; set one of its fields (e.g. {path}.{_first_field(leaf)})")
    return Target(file, keys, tp)


@dataclass(frozen=True)
class _Section:
    """A control.yaml/rig.yaml top-level key: the first path part is itself a key in the file."""

    name: str
    type: Any


def _first_field(tp: Any) -> str:
    tp = _unwrap(tp)
    if dataclasses.is_dataclass(tp):
        return dataclasses.fields(tp)[0].name
    return "…"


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


def _plain_copy(x: Any) -> Any:
    """Deep copy of YAML data (dicts, lists, scalars): much cheaper than copy.deepcopy."""
    if isinstance(x, dict):
        return {k: _plain_copy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_plain_copy(v) for v in x]
    return x


def _other_files(directory: Path) -> dict[str, bytes]:
    """The directory's other regular files (no Python, caches or hidden files), size-capped."""
    out: dict[str, bytes] = {}
    total = 0
    for path in sorted(directory.rglob("*")):
        rel = path.relative_to(directory)
        if not path.is_file() or rel.as_posix() in CONFIG_FILES or path.suffix in (".py", ".pyc") or \
                any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
            continue
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ConfigError(str(path), "", f"cannot read it ({exc.strerror or exc})") from None
        total += len(data)
        if total > EXTRA_FILES_MAX_BYTES:
            raise ConfigError(str(directory), "", f"more than {EXTRA_FILES_MAX_BYTES >> 20} MiB of files: "
                                                  "a config directory holds configs and EDS files only")
        out[rel.as_posix()] = data
    return out


@dataclass(frozen=True)
class ConfigFiles:
    """The four config files of a directory, read and parsed once (plain data: it pickles, so a
    sweep ships it to worker processes or Ray nodes that do not share the directory)."""

    directory: Path
    texts: dict[str, str]
    mappings: dict[str, dict[str, Any]]
    # every other file of the directory (relative POSIX path → bytes): what a profile reads beside
    # the four (cia402.yaml, its EDS files), so a node without the directory has them too
    extra: dict[str, bytes] = dataclasses.field(default_factory=dict)

    @classmethod
    def read(cls, directory: Path | str) -> "ConfigFiles":
        d = Path(directory)
        if not d.is_dir():
            raise ConfigError(str(d), "", "config directory not found")
        texts = {name: read_text(d / name) for name in CONFIG_FILES}
        mappings = {name: parse_mapping(texts[name], str(d / name)) for name in CONFIG_FILES}
        return cls(directory=d, texts=texts, mappings=mappings, extra=_other_files(d))

    def present(self) -> bool:
        """The directory is here, with these very files (a shared or identical file system)."""
        try:
            return all(read_text(self.directory / n) == t for n, t in self.texts.items()) and \
                all((self.directory / rel).read_bytes() == data for rel, data in self.extra.items())
        except (OSError, ConfigError):
            return False

    @contextlib.contextmanager
    def localized(self) -> Iterator["ConfigFiles"]:
        """These files on this machine: themselves when :meth:`present`, else a temporary copy of
        the directory (a Ray node of another machine), removed afterwards."""
        if self.present():
            yield self
            return
        with tempfile.TemporaryDirectory(prefix="rig-config-") as tmp:
            root = Path(tmp)
            for name, text in self.texts.items():
                (root / name).write_text(text, encoding="utf-8")
            for rel, data in self.extra.items():
                target = root / rel
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            yield dataclasses.replace(self, directory=root)

    def source(self, name: str) -> str:
        return str(self.directory / name)

    def resolved(self, overrides: Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
        """Fresh copies of the mappings with ``overrides`` (dotted path → value) applied."""
        out = {name: _plain_copy(m) for name, m in self.mappings.items()}
        for path, value in (overrides or {}).items():
            check_value(value, path)
            target = resolve_path(path, self.mappings)
            node = out[target.file]
            for key in target.keys[:-1]:
                child = node.get(key)
                if not isinstance(child, dict):
                    child = node[key] = {}
                node = child
            node[target.keys[-1]] = _plain_copy(value)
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


__all__ = ["ConfigFiles", "OverrideError", "Target", "attribute", "flatten", "parse_assignment",
           "parse_assignments", "parse_value", "resolve_path"]
