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
import re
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
    """A bad config value; ``str()`` is one line naming the file and the field (either may be
    empty: a section loaded apart from its file says only the field)."""

    def __init__(self, source: str, field: str, problem: str) -> None:
        problem = " ".join(str(problem).split())          # one line, always
        if len(problem) > 300:
            problem = problem[:297] + "..."
        self.source, self.field, self.problem = source, field, problem
        super().__init__(": ".join(p for p in (source, field, problem) if p))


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

# pydantic error type -> our words ({name}: the error's context); other types keep pydantic's message
_UNKNOWN = ("extra_forbidden", "unexpected_keyword_argument")
_WORDS = {**dict.fromkeys(_UNKNOWN, "unknown key (not a field of this section)"), "missing": "missing required key",
          **dict.fromkeys(("int_type", "int_from_float"), "expected an integer"), "float_type": "expected a number",
          "bool_type": "expected true or false", "string_type": "expected a string", "finite_number": "must be a finite number",
          **dict.fromkeys(("dict_type", "dataclass_type", "dataclass_exact_type"), "expected a mapping"),
          **dict.fromkeys(("list_type", "tuple_type"), "expected a list"), "literal_error": "expected {expected}",
          "greater_than": "must be > {gt}", "greater_than_equal": "must be >= {ge}", "less_than": "must be < {lt}",
          "less_than_equal": "must be <= {le}", "too_short": "needs at least {min_length} item(s), got {actual_length}",
          "too_long": "takes at most {max_length} item(s), got {actual_length}"}
_BARE = (*_UNKNOWN, "missing", "too_short", "too_long", "value_error")     # no ", got VALUE" after these
_TAG = re.compile(r"int|float|str|bool|none|constrained-\w+|(literal|function-\w+|list|tuple|dict)\[.*\]")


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


def _tag(part: Any) -> bool:
    """Whether a part of a pydantic error location names a union member (``int``, ``literal['auto']``,
    ``constrained-float``), not a field or a mapping's key."""
    return isinstance(part, str) and _TAG.fullmatch(part) is not None


def _config_error(exc: ValidationError, source: str, prefix: str) -> ConfigError:
    """The first problem of ``exc`` (an unknown key before all, the shallowest: a misspelt section
    explains the errors below it) as a one-line ConfigError naming the file and the field.

    The members of a union (``int | 'auto'``) fail together, at one field: "expected A or B"."""
    errors = [(tuple(p for p in e["loc"][1:] if not _tag(p)), e)        # below the holder's "value"
              for e in exc.errors(include_url=False)]
    loc, first = min(errors, key=lambda le: (0, len(le[0])) if le[1]["type"] in _UNKNOWN else (1, 0))
    words = []
    for e in (e for at, e in errors if at == loc):
        ctx = {k: f"{v:g}" if isinstance(v, float) else v for k, v in (e.get("ctx") or {}).items()}
        words.append(_WORDS[e["type"]].format(**ctx) if e["type"] in _WORDS else str(ctx.get("error", e["msg"])))
    problem = " or ".join(words).replace(" or expected ", " or ")
    if first["type"] not in _BARE:
        problem += f", got {short(first.get('input'))}"
    sub, sep, rest = problem.partition(": ")     # a validator's message may name the field: "field: problem"
    if first["type"] == "value_error" and sep and sub.replace(".", "").replace("_", "").isalnum():
        loc, problem = (*loc, sub), rest
    if first["type"] == "missing" and loc and isinstance(loc[-1], int):       # a tuple of fixed length
        loc, problem = loc[:-1], f"too few items (item {loc[-1]} missing)"
    field = prefix + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc)
    return ConfigError(source, field.removeprefix("."), problem)


def load_dataclass(cls: type[T], data: dict[str, Any], source: str, prefix: str = "") -> T:
    """Build the config dataclass ``cls`` from ``data`` with its declared types and constraints
    (pydantic, strict) and its ``__post_init__`` cross-field rules; any problem is a ConfigError.

    The data is validated as JSON: pydantic's strict mode then takes a mapping for a dataclass and
    a list for a tuple, as YAML writes them, and nothing else."""
    _plain(data, source, prefix)
    try:
        return _adapter(cls).validate_json(json.dumps({"value": data})).value
    except ValidationError as exc:
        raise _config_error(exc, source, prefix) from None


def revalidate(obj: T, source: str, prefix: str = "", **changes: Any) -> T:
    """A copy of the config dataclass ``obj`` with ``changes`` (a command-line flag, an online
    tuning step), checked by the very rules a file is: its fields go through :func:`load_dataclass`."""
    return load_dataclass(type(obj), {**dataclasses.asdict(obj), **changes}, source, prefix)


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
