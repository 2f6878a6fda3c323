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
import json
import reprlib
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import ConfigDict, TypeAdapter, ValidationError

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


# How every config is validated (pydantic): no coercion ("1" is no number, true no integer), no
# unknown keys, no NaN or infinity. Config dataclasses stay plain dataclasses (the loop reads them
# at full speed); their fields' constraints are declared as ``Annotated[float, Field(ge=...)]``.
STRICT = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)

# pydantic error type -> what the value should have been (the rest say it themselves)
_EXPECTED = {"int_type": "an integer", "int_from_float": "an integer", "float_type": "a number",
             "bool_type": "true or false", "string_type": "a string", "dict_type": "a mapping",
             "dataclass_type": "a mapping", "dataclass_exact_type": "a mapping", "list_type": "a list",
             "tuple_type": "a list", "none_required": "null", }
_BOUNDS = {"greater_than": "> {gt}", "greater_than_equal": ">= {ge}", "less_than": "< {lt}",
           "less_than_equal": "<= {le}"}


@functools.lru_cache(maxsize=None)
def _adapter(cls: type) -> TypeAdapter:
    """One validator per config type (building it is the slow part of a load). The type is held
    by a one-field dataclass carrying STRICT, which its nested dataclasses inherit: a plugin's
    options dataclass needs no pydantic of its own."""
    holder = dataclasses.make_dataclass(f"{cls.__name__}Holder", [("value", cls)])
    holder.__pydantic_config__ = STRICT
    return TypeAdapter(holder)


def _plain(value: Any, source: str, field: str) -> None:
    """Config data is names, numbers, strings, booleans, null, lists and mappings; YAML also has
    non-string keys, dates and binary, which JSON would stringify or refuse."""
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(source, field, f"keys must be names, got {short(k)}")
            _plain(v, source, f"{field}.{k[:MAX_QUOTE]}" if field else k[:MAX_QUOTE])
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _plain(v, source, f"{field}[{i}]")
    elif not isinstance(value, (str, int, float, type(None))):
        raise ConfigError(source, field, f"expected a number, string, true/false or null, got {short(value)}")


def _problem(err: dict[str, Any]) -> str:
    """One pydantic error as our wording: what was expected, and what was there."""
    kind, ctx, got = err["type"], err.get("ctx") or {}, short(err.get("input"))
    if kind == "value_error":                        # a validator's own message
        return str(ctx.get("error", err["msg"]))
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected', '').replace(' or ', ', ')}, got {got}"
    if kind in _BOUNDS:
        return f"must be {_BOUNDS[kind].format(**{k: f'{v:g}' if isinstance(v, float) else v for k, v in ctx.items()})}, got {got}"
    if kind == "missing":
        return "missing required key"
    if kind == "finite_number":
        return f"must be a finite number, got {got}"
    if kind == "too_short":
        return f"needs at least {ctx.get('min_length')} item(s), got {ctx.get('actual_length')}"
    if kind == "too_long":
        return f"takes at most {ctx.get('max_length')} item(s), got {ctx.get('actual_length')}"
    if kind in _EXPECTED:
        return f"expected {_EXPECTED[kind]}, got {got}"
    return f"{err['msg']}, got {got}"


_TYPE_TAGS = frozenset(("int", "float", "str", "bool", "none", "list", "tuple", "dict"))


def _is_tag(part: Any) -> bool:
    """Whether a pydantic error location part names a union member (``int``, ``literal['auto']``), not a field."""
    if isinstance(part, tuple):
        part = part[0] if part else 0
    return isinstance(part, str) and (part in _TYPE_TAGS or not part.isidentifier())


def _field(loc: tuple[Any, ...], prefix: str) -> str:
    """``("frames", "sync", "fields", 0, "type")`` -> ``frames.sync.fields[0].type``."""
    out = prefix
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _config_error(exc: ValidationError, cls: type, source: str, prefix: str) -> ConfigError:
    """The first problem of ``exc`` as a one-line ConfigError naming the file and the field.

    The alternatives of a union (``int | 'auto' | None``) fail together: one "expected A or B"."""
    errors = exc.errors(include_url=False)
    for e in errors:
        e["loc"] = tuple(e["loc"])[1:]           # below the holder's "value"
    # an unknown key first (the shallowest): a misspelt section explains the errors below it
    unknown = [e for e in errors if e["type"] in ("extra_forbidden", "unexpected_keyword_argument")]
    first = min(unknown, key=lambda e: len(e["loc"])) if unknown else errors[0]
    loc = first["loc"]
    union = [e for e in errors if e["loc"][:-1] == loc[:-1] and _is_tag(e["loc"][-1])] if _is_tag(loc[-1:] or 0) else []
    if len(union) > 1:
        loc = loc[:-1]
        wanted = []
        for e in union:
            what = _EXPECTED.get(e["type"]) or (e.get("ctx") or {}).get("expected") or e["msg"]
            wanted.append(what)
        return ConfigError(source, _field(loc, prefix), f"expected {' or '.join(wanted)}, got "
                                                        f"{short(first.get('input'))}")
    if first["type"] in ("extra_forbidden", "unexpected_keyword_argument"):
        return ConfigError(source, _field(loc, prefix), "unknown key (not a field of this section)")
    if first["type"] == "missing" and loc and isinstance(loc[-1], int):      # a tuple of fixed length
        return ConfigError(source, _field(loc[:-1], prefix), f"too few items (item {loc[-1]} missing)")
    problem = _problem(first)
    if first["type"] == "value_error":       # a validator may name the field: "field: problem"
        sub, sep, rest = problem.partition(": ")
        if sep and sub.replace(".", "").replace("_", "").isalnum():
            return ConfigError(source, _field((*loc, sub), prefix), rest)
    return ConfigError(source, _field(loc, prefix), problem)


def load_dataclass(cls: type[T], data: dict[str, Any], source: str, prefix: str = "") -> T:
    """Build the config dataclass ``cls`` from ``data`` with its declared types and constraints
    (pydantic, strict) and its ``__post_init__`` cross-field rules; any problem is a ConfigError.

    The data is validated as JSON: pydantic's strict mode then takes a mapping for a dataclass and
    a list for a tuple, as YAML writes them, and nothing else."""
    _plain(data, source, prefix)
    try:
        return _adapter(cls).validate_json(json.dumps({"value": data})).value
    except ValidationError as exc:
        raise _config_error(exc, cls, source, prefix) from None


def revalidate(obj: T, source: str, prefix: str = "", **changes: Any) -> T:
    """A copy of the config dataclass ``obj`` with ``changes`` (a command-line flag, an online
    tuning step), checked by the very rules a file is: its fields go through :func:`load_dataclass`."""
    return load_dataclass(type(obj), {**dataclasses.asdict(obj), **changes}, source, prefix)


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


def defaulted_fields(obj: Any, data: dict[str, Any], prefix: str = "") -> list[str]:
    """The fields of the loaded config ``obj`` (recursively) that ``data`` does not set: they took
    their defaults. A run names them, so every value it used is either in a file or named as a default."""
    out = []
    for f in dataclasses.fields(obj):
        full = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(obj, f.name)
        if f.name not in data:
            out.append(full)
        elif dataclasses.is_dataclass(value) and isinstance(data[f.name], dict):
            out += defaulted_fields(value, data[f.name], full)
    return out
