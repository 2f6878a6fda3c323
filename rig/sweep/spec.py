"""The sweep file: what to vary, checked in full before any run starts.

```yaml
duration: 10            # s of lockstep per run (default: control.yaml loop.duration)
fixed:                  # values for every run, any dotted config path (rig.config.overrides)
  sensing.velocity_cutoff_hz: 40
grid:                   # cartesian product, first axis slowest
  sensing.scheme: [zoh, foh]
  sensing.filter_cutoff_hz: [100, 200]
random:                 # n samples over ranges, each crossed with every grid point
  n: 0
  seed: 1               # also the sweep's seed, from which repeat seeds derive
  ranges: {plant.J: {low: 0.004, high: 0.005, log: false}}
repeat: 1               # runs per point; > 1: sim.faults.seed derives from seed and run id
log: false              # an MCAP session per run under DIR/sessions/
```
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from rig.config.overrides import OverrideError, check_value, exponent_floats, resolve_path

SEED_PATH = "sim.faults.seed"
TOP_KEYS = ("duration", "fixed", "grid", "random", "repeat", "log")


class SweepFileError(ValueError):
    """A bad sweep file; ``str()`` is one line naming the file and the entry."""

    def __init__(self, source: str, where: str, problem: str) -> None:
        super().__init__(f"{source}: {where}: {problem}" if where else f"{source}: {problem}")


@dataclass(frozen=True)
class Range:
    low: float
    high: float
    log: bool = False

    def sample(self, u: float) -> float:
        """The value at quantile ``u`` in [0, 1): uniform, or uniform in log."""
        if self.log:
            return math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


@dataclass(frozen=True)
class RandomSpec:
    n: int = 0
    seed: int = 0
    ranges: dict[str, Range] = field(default_factory=dict)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep. ``duration`` None: the config's loop.duration."""

    duration: float | None = None
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    random: RandomSpec = field(default_factory=RandomSpec)
    repeat: int = 1
    log: bool = False

    @property
    def axes(self) -> list[str]:
        """The swept paths, in the order of results.csv's columns."""
        return list(self.grid) + [p for p in self.random.ranges if p not in self.grid]

    @property
    def seed(self) -> int:
        return self.random.seed


def _number(value: Any, source: str, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SweepFileError(source, where, f"expected a finite number, got {value!r}")
    if positive and not value > 0:
        raise SweepFileError(source, where, f"must be positive, got {value!r}")
    return float(value)


def _integer(value: Any, source: str, where: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise SweepFileError(source, where, f"expected an integer >= {low}, got {value!r}")
    return value


def _mapping(value: Any, source: str, where: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SweepFileError(source, where, f"expected a mapping, got {value!r}")
    return value


def _path(path: Any, source: str, where: str, mappings: Mapping[str, Any] | None) -> str:
    if not isinstance(path, str):
        raise SweepFileError(source, where, f"expected a dotted config path, got {path!r}")
    try:
        resolve_path(path, mappings)
    except OverrideError as exc:
        raise SweepFileError(source, f"{where}.{exc.path}" if where else exc.path, exc.problem) from None
    return path


def _value(value: Any, source: str, where: str) -> Any:
    value = exponent_floats(value)
    try:
        check_value(value)
    except OverrideError as exc:
        raise SweepFileError(source, where, exc.problem) from None
    return value


def parse_sweep(data: Any, source: str, mappings: Mapping[str, Any] | None = None) -> SweepSpec:
    """Check a sweep file's mapping: keys, types, paths (against the config files' ``mappings``)."""
    data = _mapping(data, source, "")
    for key in data:
        if key not in TOP_KEYS:
            raise SweepFileError(source, str(key), f"unknown key (expected one of: {', '.join(TOP_KEYS)})")
    duration = data.get("duration")
    if duration is not None:
        duration = _number(duration, source, "duration", positive=True)
    fixed = {_path(p, source, "fixed", mappings): _value(v, source, f"fixed.{p}")
             for p, v in _mapping(data.get("fixed"), source, "fixed").items()}
    grid: dict[str, list[Any]] = {}
    for p, values in _mapping(data.get("grid"), source, "grid").items():
        _path(p, source, "grid", mappings)
        if not isinstance(values, list):
            raise SweepFileError(source, f"grid.{p}", f"expected a list of values, got {values!r}")
        if not values:
            raise SweepFileError(source, f"grid.{p}", "empty list: nothing to sweep")
        grid[p] = [_value(v, source, f"grid.{p}[{i}]") for i, v in enumerate(values)]
    rnd = _mapping(data.get("random"), source, "random")
    for key in rnd:
        if key not in ("n", "seed", "ranges"):
            raise SweepFileError(source, f"random.{key}", "unknown key (expected one of: n, seed, ranges)")
    ranges: dict[str, Range] = {}
    for p, r in _mapping(rnd.get("ranges"), source, "random.ranges").items():
        _path(p, source, "random.ranges", mappings)
        where = f"random.ranges.{p}"
        r = _mapping(r, source, where)
        for key in r:
            if key not in ("low", "high", "log"):
                raise SweepFileError(source, f"{where}.{key}", "unknown key (expected one of: low, high, log)")
        if "low" not in r or "high" not in r:
            raise SweepFileError(source, where, "needs low and high")
        low = _number(exponent_floats(r["low"]), source, f"{where}.low")
        high = _number(exponent_floats(r["high"]), source, f"{where}.high")
        log = r.get("log", False)
        if not isinstance(log, bool):
            raise SweepFileError(source, f"{where}.log", f"expected true or false, got {log!r}")
        if not low < high:
            raise SweepFileError(source, where, f"low ({low:g}) must be below high ({high:g})")
        if log and not low > 0:
            raise SweepFileError(source, where, "a log range needs low > 0")
        if p in grid:
            raise SweepFileError(source, where, "is also a grid axis")
        ranges[p] = Range(low, high, log)
    n = _integer(rnd.get("n", 0), source, "random.n", 0)
    if ranges and n == 0:
        raise SweepFileError(source, "random.n", "ranges given but n is 0")
    if n and not ranges:
        raise SweepFileError(source, "random.ranges", f"n is {n} but no ranges given")
    seed = _integer(rnd.get("seed", 0), source, "random.seed", 0)
    repeat = _integer(data.get("repeat", 1), source, "repeat", 1)
    log = data.get("log", False)
    if not isinstance(log, bool):
        raise SweepFileError(source, "log", f"expected true or false, got {log!r}")
    for p in fixed:
        if p in grid or p in ranges:
            raise SweepFileError(source, f"fixed.{p}", "is also swept (grid or random)")
    if not grid and not ranges:
        raise SweepFileError(source, "grid", "empty: nothing to sweep (give grid axes or random ranges)")
    if repeat > 1 and (SEED_PATH in fixed or SEED_PATH in grid or SEED_PATH in ranges):
        raise SweepFileError(source, "repeat", f"repeat > 1 derives {SEED_PATH} itself; do not also set it")
    return SweepSpec(duration=duration, fixed=fixed, grid=grid, random=RandomSpec(n, seed, ranges),
                     repeat=repeat, log=log)


def load_sweep(path: Path | str, mappings: Mapping[str, Any] | None = None) -> SweepSpec:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepFileError(str(path), "", f"cannot read ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise SweepFileError(str(path), f"line {mark.line + 1}" if mark is not None else "",
                             f"invalid YAML: {getattr(exc, 'problem', None) or exc}") from None
    return parse_sweep(data, str(path), mappings)
