"""Strict YAML → dataclass loading shared by drivers, sim_device and rig.

A lab config with a typo must fail loudly, naming the file and the field, before anything
touches the bus; so unknown keys, missing required keys and wrong types are all errors.
Only ``yaml.safe_load`` is used: nothing in a config can run code. YAML's ``.nan``/``.inf``
are rejected for every float field (a NaN gain or an infinite limit would pass ``x > 0``-style
range checks and reach the bus).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A bad config value; ``str()`` is one line naming the file and the field."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        self.source, self.field, self.problem = source, field, problem
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {problem}")


def read_yaml(path: Path | str) -> dict[str, Any]:
    """Read a YAML mapping with safe_load; unreadable or non-mapping files are ConfigErrors."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot read ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(str(path), where, f"invalid YAML: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", "top level must be a mapping")
    return data


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _convert(value: Any, tp: Any, source: str, field: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, source, field)
            except ConfigError as exc:
                errors.append(exc.problem)
        raise ConfigError(source, field, errors[0] if len(errors) == 1 else
                          f"expected {' or '.join(_type_name(a) for a in args)}, got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(source, field, f"must be one of {', '.join(map(repr, args))}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(source, field, f"expected a mapping, got {value!r}")
        return load_dataclass(tp, value, source, field)
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(source, field, f"expected a list, got {value!r}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], source, f"{field}[{i}]") for i, v in enumerate(value))
        if origin is tuple:
            if len(value) != len(args):
                raise ConfigError(source, field, f"expected {len(args)} items, got {len(value)}")
            return tuple(_convert(v, a, source, f"{field}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        return [_convert(v, args[0], source, f"{field}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(source, field, f"expected a mapping, got {value!r}")
        return {_convert(k, args[0], source, field): _convert(v, args[1], source, f"{field}.{k}")
                for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, field, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(source, field, f"must be a finite number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, field, f"expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, field, f"expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, field, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"strict_config cannot load type {tp!r} (field {field})")


@functools.lru_cache(maxsize=None)
def _type_hints(cls: type) -> dict[str, Any]:
    """typing.get_type_hints, once per class: it re-evaluates every annotation string each call,
    which was most of a config load (a sweep loads one per run)."""
    return typing.get_type_hints(cls)


def load_dataclass(cls: type[T], data: dict[str, Any], source: str, prefix: str = "") -> T:
    """Build ``cls`` from ``data``; every key must be a field and every value the field's type.

    After construction, a ``validate()`` method on the dataclass (if any) may raise ValueError;
    its message is re-raised as a ConfigError naming the file and the dataclass's path.
    """
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            name = f"{prefix}.{key}" if prefix else str(key)
            raise ConfigError(source, name, f"unknown key (expected one of: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        full = f"{prefix}.{name}" if prefix else name
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], source, full)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(source, full, "missing required key")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ValueError as exc:
            msg = str(exc)
            # validate() may name the offending sub-field as "field: problem"
            sub, sep, problem = msg.partition(": ")
            if sep and sub in fields:
                raise ConfigError(source, f"{prefix}.{sub}" if prefix else sub, problem) from None
            raise ConfigError(source, prefix, msg) from None
    return obj


def load_file(cls: type[T], path: Path | str, section: str | None = None) -> T:
    """Load a dataclass from a YAML file (or from one top-level ``section`` of it)."""
    data = read_yaml(path)
    if section is not None:
        if section not in data:
            raise ConfigError(str(path), section, "missing required section")
        data = data[section]
        if not isinstance(data, dict):
            raise ConfigError(str(path), section, "expected a mapping")
    return load_dataclass(cls, data, str(path), section or "")
