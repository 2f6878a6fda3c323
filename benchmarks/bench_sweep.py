#!/usr/bin/env python3
"""Sweep throughput: ten-second lockstep runs through `rig sweep`, start-up included.

    python benchmarks/bench_sweep.py                  # 40 runs with --jobs 1 and --jobs 2, then 1,000 runs
    python benchmarks/bench_sweep.py --runs 200       # a smaller big sweep
    python benchmarks/bench_sweep.py --engine ray     # the same through a local Ray

Each figure is the wall time of a fresh `rig sweep FILE --out DIR` process, from its start to its
exit (imports, the worker pool, planning, every run, results.csv/summary.md with plots), into a
new output directory (nothing resumed); also the CPU time of that process tree. Targets (issue 15): 1,000 ten-second runs < 75 s and
40 runs <= 3.5 s on this 2-core machine. Run it on an idle machine: other load shows up directly.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

SCHEMES = ["zoh", "foh", "zoh+filter", "foh+filter"]
TARGETS = {40: 3.5, 1000: 75.0}


def sweep_file(d: Path, runs: int, duration: float) -> Path:
    """``runs`` distinct runs: 4 schemes × ``runs/4`` filter cutoffs (all below Nyquist)."""
    n = max(1, runs // len(SCHEMES))
    cutoffs = [round(100.0 + 300.0 * i / max(1, n - 1), 3) for i in range(n)]
    p = d / f"sweep_{runs}.yaml"
    p.write_text(yaml.safe_dump({"duration": duration, "grid": {"sensing.scheme": SCHEMES,
                                                                 "sensing.filter_cutoff_hz": cutoffs}}))
    return p


def timed_sweep(file: Path, out: Path, jobs: int | None, engine: str) -> dict:
    cmd = [sys.executable, "-m", "rig.cli", "sweep", str(file), "--out", str(out), "--quiet", "--engine", engine]
    if jobs is not None:
        cmd += ["--jobs", str(jobs)]
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)     # the sweep process and its workers
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    if proc.returncode != 0:
        raise SystemExit(f"bench_sweep: {' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")
    rows = (out / "results.csv").read_text().splitlines()[1:]
    run_walls = [float(line.split(",")[2]) for line in (out / "timings.csv").read_text().splitlines()[1:]]
    return {"runs": len(rows), "jobs": jobs, "engine": engine, "wall_s": wall, "cpu_s": cpu,
            "run_wall_sum_s": sum(run_walls), "completed": sum(r.endswith(",0,completed") for r in rows)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=1000, help="runs of the big sweep (default 1000)")
    p.add_argument("--small", type=int, default=40, help="runs of the --jobs 1 / --jobs 2 comparison (default 40)")
    p.add_argument("--duration", type=float, default=10.0, help="s of lockstep per run (default 10)")
    p.add_argument("--engine", choices=("local", "ray"), default="local")
    p.add_argument("--skip-big", action="store_true", help="only the small comparison")
    p.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    a = p.parse_args()
    cores = len(os.sched_getaffinity(0))
    print(f"bench_sweep: {a.duration:g} s lockstep runs, engine {a.engine}, {cores} cores, "
          f"load average {os.getloadavg()[0]:.2f}")
    results = []
    with tempfile.TemporaryDirectory(prefix="rig-bench-sweep-") as tmp:
        d = Path(tmp)
        small = sweep_file(d, a.small, a.duration)
        for jobs in (1, 2):
            results.append(timed_sweep(small, d / f"small_j{jobs}", jobs, a.engine))
        if not a.skip_big:
            results.append(timed_sweep(sweep_file(d, a.runs, a.duration), d / "big", None, a.engine))
    print(f"{'runs':>6} {'jobs':>5} {'wall s':>8} {'s/run':>7} {'sim×real':>9} {'in-run s':>9} {'CPU s':>7} "
          f"{'target':>10}")
    for r in results:
        target = TARGETS.get(r["runs"])
        mark = "" if target is None else f"{'≤' if r['runs'] == 40 else '<'} {target:g} s " + \
            ("met" if r["wall_s"] <= target else "NOT met")
        speed = r["runs"] * a.duration / r["wall_s"]
        print(f"{r['runs']:>6} {r['jobs'] or cores:>5} {r['wall_s']:>8.2f} {r['wall_s'] / r['runs']:>7.3f} "
              f"{speed:>9.0f} {r['run_wall_sum_s']:>9.1f} {r['cpu_s']:>7.1f} {mark:>10}")
        if r["completed"] != r["runs"]:
            print(f"       ({r['runs'] - r['completed']} runs did not complete)")
    j1, j2 = results[0]["wall_s"], results[1]["wall_s"]
    print(f"--jobs 2 vs --jobs 1 on {a.small} runs: {j1 / j2:.2f}× faster")
    if not a.skip_big:
        big = results[2]
        print(f"{big['runs']} runs extrapolate to {big['wall_s'] / big['runs'] * 1000:.1f} s per 1,000 runs")
    print(f"load average at the end {os.getloadavg()[0]:.2f} (CPU s: user+system of the sweep process and its "
          f"workers, a figure other load on the cores does not inflate much)")
    if a.json:
        a.json.write_text(json.dumps({"duration": a.duration, "cores": cores, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
