"""Strict YAML → dataclass loading shared by drivers, sim_device and rig.

A lab config with a typo must fail loudly, naming the file and the field, before anything
touches the bus; so unknown keys, missing required keys and wrong types are all errors.
Only a SafeLoader subclass is used: nothing in a config can run code. YAML's ``.nan``/``.inf``
are rejected for every float field (a NaN gain or an infinite limit would pass ``x > 0``-style
range checks and reach the bus).

The file itself is checked before any value is used, each with its own one-line reason:
too large, empty, not UTF-8 text, binary (NUL bytes), nested deeper than ``MAX_DEPTH``,
aliases that expand to more than ``MAX_NODES`` nodes (or refer to themselves), duplicate
mapping keys (YAML says last wins; a lab config with two ``gains:`` is a mistake), integers
wider than 64 bits. No message quotes more than ``MAX_QUOTE`` characters of a value.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import reprlib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")

MAX_BYTES = 256 * 1024     # a config is a few kB; anything this large is not one
MAX_DEPTH = 32             # mapping/sequence nesting (the deepest real config is 4)
MAX_NODES = 20_000         # nodes after alias expansion (an alias bomb expands exponentially)
MAX_QUOTE = 80             # characters of a value an error message may quote
NL = b"\n"
INT_LIMIT = 1 << 63        # integers beyond 64 bits are no config value (and overflow floats, C calls)

_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = MAX_QUOTE
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 4
_repr.maxlevel = 2
_repr.maxlong = 40


def short(value: Any) -> str:
    """A repr of ``value`` of at most MAX_QUOTE characters, cheap even for huge or shared values."""
    try:
        text = _repr.repr(value)
    except (ValueError, RecursionError):        # e.g. an int too long to print
        text = f"<{type(value).__name__}>"
    return text if len(text) <= MAX_QUOTE else text[:MAX_QUOTE - 3] + "..."


class ConfigError(ValueError):
    """A bad config value; ``str()`` is one line naming the file and the field."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        problem = " ".join(str(problem).split())          # one line, always
        if len(problem) > 300:
            problem = problem[:297] + "..."
        self.source, self.field, self.problem = source, field, problem
        where = f"{source}: {field}" if field else source
        super().__init__(f"{where}: {problem}")


class _YamlLimit(Exception):
    """Raised inside the loader: (line, problem)."""

    def __init__(self, line: int | None, problem: str) -> None:
        super().__init__(problem)
        self.line, self.problem = line, problem


def _line(node_or_mark: Any) -> int | None:
    mark = getattr(node_or_mark, "start_mark", node_or_mark)
    return mark.line + 1 if mark is not None and hasattr(mark, "line") else None


# libyaml's scanner and parser when PyYAML has them (5-10x faster), PyYAML's own otherwise; the
# composer is always PyYAML's Python one, so that nesting depth is counted as nodes are built.
try:
    from yaml._yaml import CParser as _Parser
except ImportError:                     # PyYAML without libyaml
    _Parser = None


class _PyParser(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser):
    def __init__(self, stream: str) -> None:
        yaml.reader.Reader.__init__(self, stream)
        yaml.scanner.Scanner.__init__(self)
        yaml.parser.Parser.__init__(self)


class StrictLoader(yaml.composer.Composer, _Parser or _PyParser, yaml.constructor.SafeConstructor,
                   yaml.resolver.Resolver):
    """A safe loader that refuses deep nesting and duplicate keys, and bounds integer width."""

    def __init__(self, stream: str) -> None:
        (_Parser or _PyParser).__init__(self, stream)
        yaml.composer.Composer.__init__(self)
        yaml.constructor.SafeConstructor.__init__(self)
        yaml.resolver.Resolver.__init__(self)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.events.SequenceStartEvent, yaml.events.MappingStartEvent):
            self._depth += 1
            if self._depth > MAX_DEPTH:
                raise _YamlLimit(_line(self.peek_event()), f"nested deeper than {MAX_DEPTH} levels")
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen: dict[Any, int | None] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key, -1)
                except TypeError:
                    raise _YamlLimit(_line(key_node), f"a mapping key must be a plain value, got "
                                                      f"{short(key)}") from None
                if first != -1:
                    raise _YamlLimit(_line(key_node), f"duplicate key {short(key)} (first on line {first})")
                seen[key] = _line(key_node)
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node: Any) -> int:
        digits = sum(ch.isalnum() for ch in str(node.value))
        if digits > 40:
            raise _YamlLimit(_line(node), f"integer of {digits} digits is out of range")
        value = super().construct_yaml_int(node)
        if not -INT_LIMIT <= value < INT_LIMIT:
            raise _YamlLimit(_line(node), f"integer {short(value)} is out of range (more than 64 bits)")
        return value


StrictLoader.yaml_constructors = dict(yaml.constructor.SafeConstructor.yaml_constructors)
StrictLoader.add_constructor("tag:yaml.org,2002:int", StrictLoader.construct_yaml_int)


def _check_expansion(root: Any) -> None:
    """Count the nodes the document expands to (aliases counted each time they are used)
    without expanding it: sizes are memoised per node, so an alias bomb costs O(file)."""
    size: dict[int, int] = {}
    active: set[int] = set()
    stack: list[tuple[Any, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            active.discard(key)
            n = 1
            if isinstance(node, yaml.SequenceNode):
                n += sum(size[id(c)] for c in node.value)
            elif isinstance(node, yaml.MappingNode):
                n += sum(size[id(k)] + size[id(v)] for k, v in node.value)
            if n > MAX_NODES:
                raise _YamlLimit(_line(node), f"aliases expand to more than {MAX_NODES} values "
                                              f"(an alias bomb?)")
            size[key] = n
            continue
        if key in size:
            continue
        if key in active:
            raise _YamlLimit(_line(node), "an alias refers to the value that contains it (recursive)")
        if isinstance(node, yaml.ScalarNode):
            size[key] = 1
            continue
        active.add(key)
        stack.append((node, True))
        children = node.value if isinstance(node, yaml.SequenceNode) else \
            [c for kv in node.value for c in kv]
        for child in children:
            if id(child) in active:
                raise _YamlLimit(_line(child), "an alias refers to the value that contains it (recursive)")
            if id(child) not in size:
                stack.append((child, False))


def parse_yaml(text: str, source: str) -> Any:
    """YAML text → plain data with the StrictLoader and the expansion check; ConfigError on any problem."""
    loader = StrictLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expansion(node)
        return loader.construct_document(node)
    except _YamlLimit as exc:
        raise ConfigError(source, f"line {exc.line}" if exc.line else "", exc.problem) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}" if mark is not None else ""
        problem = exc.problem or exc.context or "invalid YAML"
        raise ConfigError(source, where, f"invalid YAML: {problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(source, "", f"invalid YAML: {str(exc).splitlines()[0] if str(exc) else 'error'}") from None
    finally:
        loader.dispose()


def read_text(path: Path | str) -> str:
    """A config file's text; unreadable, oversized, binary and non-UTF-8 files are ConfigErrors."""
    path = Path(path)
    source = str(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise ConfigError(source, "", f"cannot read ({exc.strerror or exc})") from None
    if len(raw) > MAX_BYTES:
        raise ConfigError(source, "", f"file larger than {MAX_BYTES // 1024} KiB: not a config file")
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ConfigError(source, f"line {raw.count(NL, 0, nul) + 1}",
                          f"binary file (NUL byte at offset {nul}): not YAML text")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(source, f"line {raw.count(NL, 0, exc.start) + 1}",
                          f"not UTF-8 text (byte 0x{raw[exc.start]:02X} at offset {exc.start})") from None


def parse_mapping(text: str, source: str) -> dict[str, Any]:
    """A config file's text → its top-level mapping; an empty file is an error, not the defaults."""
    data = parse_yaml(text, source)
    if data is None:
        raise ConfigError(source, "", "empty file (no settings): a config file must say what it sets")
    if not isinstance(data, dict):
        raise ConfigError(source, "", f"top level must be a mapping, got {type(data).__name__}")
    return data


def read_yaml(path: Path | str) -> dict[str, Any]:
    """Read a YAML mapping; every way a file can be unusable is its own one-line ConfigError."""
    return parse_mapping(read_text(path), str(path))


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    """The resolved field types of a config dataclass (resolving them is the slow part of a load)."""
    return typing.get_type_hints(cls)


def _type_name(tp: Any) -> str:
    """What a value of ``tp`` looks like in YAML, for 'expected X or Y' messages."""
    if tp is type(None):
        return "null"
    if typing.get_origin(tp) is typing.Literal:
        return " or ".join(map(repr, typing.get_args(tp)))
    words = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
    return words.get(tp, getattr(tp, "__name__", str(tp).replace("typing.", "")))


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
                          f"expected {' or '.join(_type_name(a) for a in args)}, got {short(value)}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(source, field, f"must be one of {', '.join(map(repr, args))}, got {short(value)}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(source, field, f"expected a mapping, got {short(value)}")
        return load_dataclass(tp, value, source, field)
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(source, field, f"expected a list, got {short(value)}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], source, f"{field}[{i}]") for i, v in enumerate(value))
        if origin is tuple:
            if len(value) != len(args):
                raise ConfigError(source, field, f"expected {len(args)} items, got {len(value)}")
            return tuple(_convert(v, a, source, f"{field}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        return [_convert(v, args[0], source, f"{field}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(source, field, f"expected a mapping, got {short(value)}")
        return {_convert(k, args[0], source, field): _convert(v, args[1], source, f"{field}.{k[:MAX_QUOTE] if isinstance(k, str) else short(k)}")
                for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, field, f"expected a number, got {short(value)}")
        if isinstance(value, int) and not -1e300 < value < 1e300:
            raise ConfigError(source, field, f"number {short(value)} is out of range")
        if not math.isfinite(value):
            raise ConfigError(source, field, f"must be a finite number, got {short(value)}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, field, f"expected an integer, got {short(value)}")
        if not -INT_LIMIT <= value < INT_LIMIT:
            raise ConfigError(source, field, f"integer {short(value)} is out of range (more than 64 bits)")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, field, f"expected true or false, got {short(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, field, f"expected a string, got {short(value)}")
        return value
    raise TypeError(f"strict_config cannot load type {tp!r} (field {field})")


def load_dataclass(cls: type[T], data: dict[str, Any], source: str, prefix: str = "") -> T:
    """Build ``cls`` from ``data``; every key must be a field and every value the field's type.

    After construction, a ``validate()`` method on the dataclass (if any) may raise ValueError;
    its message is re-raised as a ConfigError naming the file and the dataclass's path.
    """
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            name = f"{prefix}.{short(key) if not isinstance(key, str) else key[:MAX_QUOTE]}" if prefix \
                else (key[:MAX_QUOTE] if isinstance(key, str) else short(key))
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
        except (ValueError, ArithmeticError) as exc:
            msg = str(exc) if isinstance(exc, ValueError) else f"out of range ({exc})"
            # validate() may name the offending sub-field as "field: problem" (or "field.key...: problem")
            sub, sep, problem = msg.partition(": ")
            if sep and sub.partition(".")[0] in fields:
                raise ConfigError(source, f"{prefix}.{sub}" if prefix else sub, problem) from None
            raise ConfigError(source, prefix, msg) from None
    return obj


def load_file(cls: type[T], path: Path | str, section: str | None = None) -> T:
    """Load a dataclass from a YAML file, or from its one top-level ``section`` (then any other
    top-level key is an unknown key, as inside a section)."""
    data = read_yaml(path)
    if section is not None:
        data = only_section(data, section, str(path))
    return load_dataclass(cls, data, str(path), section or "")


def only_section(data: dict[str, Any], section: str, source: str, others: tuple[str, ...] = ()) -> dict[str, Any]:
    """The mapping under ``section``; any top-level key but it and ``others`` (read by someone
    else) is an unknown key."""
    for key in data:
        if key != section and key not in others:
            name = key[:MAX_QUOTE] if isinstance(key, str) else short(key)
            raise ConfigError(source, name, f"unknown key (expected one of: {', '.join((*others, section))})")
    if section not in data:
        raise ConfigError(source, section, "missing required section")
    value = data[section]
    if not isinstance(value, dict):
        raise ConfigError(source, section, f"expected a mapping, got {short(value)}")
    return value


def defaulted_fields(cls: type, data: dict[str, Any], prefix: str = "") -> list[str]:
    """The fields of ``cls`` (recursively) that ``data`` does not set: they took their defaults.
    A run names them, so every value it used is either in a file or named as a default."""
    out = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        full = f"{prefix}.{f.name}" if prefix else f.name
        if f.name not in data:
            out.append(full)
        elif dataclasses.is_dataclass(hints[f.name]) and isinstance(data[f.name], dict):
            out += defaulted_fields(hints[f.name], data[f.name], full)
    return out
