"""A sweep expanded into runs, each config resolved (and refused or keyed) before any run starts.

Order: grid points in cartesian order (first axis slowest), each crossed with the random
samples in draw order, each repeated ``repeat`` times. That order is results.csv's.
"""
from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.config_io.strict_yaml import ConfigError

from rig.analysis.stability import stability_problem
from rig.config.load import RigConfig, load_config
from rig.config.files import ConfigFiles
from rig.config.overrides import OverrideError
from rig.sweep.spec import SEED_PATH, SweepFileError, SweepSpec

KEY_VERSION = 1     # bump when what a finished run stores changes (resume then re-runs everything)


@dataclass(frozen=True)
class Task:
    """One run for a worker: overrides on top of the config files, and its resume key."""

    run_id: str
    overrides: dict[str, Any]
    key: str
    tag: Any = None          # passed through to the evaluator (e.g. the study keeps error arrays)
    weight: float = 1.0      # expected cost (simulated seconds), to schedule long runs first


@dataclass(frozen=True)
class PlannedRun:
    run_id: str
    values: dict[str, Any]   # the swept values of this run (results.csv's columns), plus repeat/seed
    task: Task | None        # None: the config checks refused this point
    refused: str = ""
    scheme: str = ""         # its sensing scheme (the summary's lines)


def repeat_seed(sweep_seed: int, run_id: str) -> int:
    """A run's sim.faults.seed: a hash of the sweep seed and the run id (stable across machines)."""
    digest = hashlib.sha256(f"rig-sweep/{sweep_seed}/{run_id}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFF_FFFF


def config_key(cfg: RigConfig, extra: Any = None) -> str:
    """Hash of a run's fully resolved config: what resume matches finished runs on."""
    blob = json.dumps({"v": KEY_VERSION, "config": cfg.resolved(), "extra": extra}, sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def points(spec: SweepSpec) -> list[dict[str, Any]]:
    """Every point's swept values (grid × random samples)."""
    grid = [dict(zip(spec.grid, combo)) for combo in itertools.product(*spec.grid.values())] or [{}]
    samples: list[dict[str, Any]] = [{}]
    if spec.random.n:
        rng = np.random.default_rng(spec.random.seed)
        u = rng.random((spec.random.n, len(spec.random.ranges)))
        samples = [{p: r.sample(float(u[i, j])) for j, (p, r) in enumerate(spec.random.ranges.items())}
                   for i in range(spec.random.n)]
    return [g | s for g in grid for s in samples]


def plan(spec: SweepSpec, files: ConfigFiles, source: str = "sweep", tag: Any = None,
         allow_unstable: bool = False) -> list[PlannedRun]:
    """Resolve every run's config. A point the config checks refuse (a bad combination, or a
    closed loop the model calls unstable unless ``allow_unstable``, as `rig run` does) becomes a
    refused run; a value that no point can use (refused wherever it appears) makes the whole
    file bad (SweepFileError)."""
    pts = points(spec)
    width = max(4, len(str(len(pts) - 1)))
    base: dict[str, Any] = {"loop.clock": "sim"}
    if spec.duration is not None:
        base["loop.duration"] = spec.duration
    runs: list[PlannedRun] = []
    file_scheme = (files.mappings["control.yaml"].get("sensing") or {}).get("scheme", "")
    for i, values in enumerate(pts):
        for r in range(spec.repeat):
            run_id = f"{i:0{width}d}" if spec.repeat == 1 else f"{i:0{width}d}.{r}"
            overrides = base | spec.fixed | values
            shown = dict(values)
            if spec.repeat > 1:
                seed = repeat_seed(spec.seed, run_id)
                overrides[SEED_PATH] = seed
                shown |= {"repeat": r, "seed": seed}
            try:
                cfg = load_config(files=files, overrides=overrides)
            except (ConfigError, OverrideError) as exc:
                runs.append(PlannedRun(run_id, shown, None, str(exc),
                                       str(overrides.get("sensing.scheme", file_scheme))))
                continue
            if cfg.control.loop.clock != "sim":
                raise SweepFileError(source, "loop.clock", "a sweep runs lockstep (clock sim) only")
            problem = None if allow_unstable else stability_problem(cfg)
            if problem:
                runs.append(PlannedRun(run_id, shown, None, f"{problem[0]}: {problem[1]}", cfg.control.sensing.scheme))
                continue
            key = config_key(cfg, {"log": spec.log, "tag": tag})
            runs.append(PlannedRun(run_id, shown, Task(run_id, overrides, key, tag, cfg.control.loop.duration),
                                   scheme=cfg.control.sensing.scheme))
    _check_values(spec, runs, source)
    return runs


def _check_values(spec: SweepSpec, runs: list[PlannedRun], source: str) -> None:
    if all(r.task is None for r in runs):
        raise SweepFileError(source, "", f"every run is refused by the config checks, e.g. {runs[0].refused}")
    for path, values in spec.grid.items():
        for i, v in enumerate(values):
            with_v = [r for r in runs if _same(r.values.get(path), v)]
            if with_v and all(r.task is None for r in with_v):
                raise SweepFileError(source, f"grid.{path}[{i}]", f"{v!r} is refused in every run: {with_v[0].refused}")


def _same(a: Any, b: Any) -> bool:
    return type(a) is type(b) and a == b
