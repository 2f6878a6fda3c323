"""`rig identify --clock real` on the embedded device: real-time pacing (issue 25's real-clock item).

In real time the simulated device integrates over the wall-clock intervals between the frames it
receives (rig.sim_device.runner), so the samples carry the loop's jitter and the command takes
effect when it arrives: unlike lockstep, what the fit assumes (u held exactly over each period) is
only approximately true. Each plant is drawn as benchmarks/identify_accuracy.py draws it (Table 1
± 30 %, Coulomb friction), put into the simulator with ``--set sim.plant.*``, and identified by
the command itself; the errors are checked against twice the lockstep tolerances (a1, b0 2 %,
a2 6 %, c max(20 %, 0.04 rad/s²)). Wall-clock figures: not a unit test (docs/identify.md).

    .venv/bin/python benchmarks/identify_realclock.py [--seeds 1 2 3] [--duration 16] [--boot 4] [--clock real]
                                                      [--set sim.master_timeout_ms=200]
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

FIELDS = ("m", "l", "J", "Ra", "Kb", "Ki", "b")


def _accuracy_module():
    """benchmarks/identify_accuracy.py, whose draw of the plants this shares (benchmarks/ is no package)."""
    spec = importlib.util.spec_from_file_location("identify_accuracy", Path(__file__).with_name("identify_accuracy.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(seed: int, clock: str, duration: float, boot: int, out: Path, extra: list[str]) -> dict:
    from rig.analysis.stats import overrun
    from rig.cli import main
    from rig.session.reader import load_session
    params, c = _accuracy_module().draw(seed)
    sets = [f"sim.plant.{k}={getattr(params, k)!r}" for k in FIELDS] + [f"sim.plant.coulomb={c * params.J!r}"] + extra
    argv = ["identify", "--clock", clock, "--duration", repr(duration), "--boot", str(boot), "--quiet",
            "--out", str(out)] + [a for s in sets for a in ("--set", s)]
    sink = io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        code = main(argv)
    wall = time.monotonic() - t0
    if code != 0:
        return {"seed": seed, "error": sink.getvalue().strip().splitlines()[-1], "wall": wall}
    doc = yaml.safe_load((out / "plant.yaml").read_text())
    s = load_session(doc["excitation"]["session"])
    late = overrun(s.ticks["lateness"], s.ticks["latency"], s.period) if clock == "real" else np.zeros(1)
    true = {"a1": params.stiffness, "a2": params.damping, "b0": params.gain, "coulomb": c}
    got = doc["identified"]
    rel = {k: (got[k] - v) / v for k, v in true.items()}
    ok = (abs(rel["a1"]) <= 0.02 and abs(rel["b0"]) <= 0.02 and abs(rel["a2"]) <= 0.06
          and abs(got["coulomb"] - c) <= max(0.2 * c, 0.04))
    return {"seed": seed, "c": c, "rel": rel, "ok": ok, "fit": doc["fit_percent"], "missed": int(np.sum(late > 0.0)),
            "lost": int(np.sum(s.ticks["missed"])), "amp": doc["excitation"]["amplitude_v"],
            "trials": len(doc["excitation"]["trials"]), "wall": wall}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=16.0)
    ap.add_argument("--boot", type=int, default=4)
    ap.add_argument("--clock", choices=("real", "sim"), default="real")
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", dest="settings",
                    help="a further --set for rig identify, e.g. sim.master_timeout_ms=200")
    args = ap.parse_args()
    print(f"rig identify --clock {args.clock}, {args.duration:g} s chirp"
          + "".join(f", --set {x}" for x in args.settings)
          + f"; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs at the start")
    print("| seed | c (rad/s²) | A (V) | trials | a1 err | a2 err | b0 err | c err | within 2× tolerances | "
          "fit % | missed deadlines | lost samples | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)                          # rig identify's session goes to ./sessions
        try:
            for seed in args.seeds:
                r = run(seed, args.clock, args.duration, args.boot, Path(tmp) / f"id{seed}", args.settings)
                if "error" in r:
                    print(f"| {seed} | {r['error']} |" + " |" * 11, flush=True)
                    continue
                e = r["rel"]
                print(f"| {seed} | {r['c']:.3f} | {r['amp']:.3g} | {r['trials']} | {e['a1']:+.2e} | {e['a2']:+.2e} | "
                      f"{e['b0']:+.2e} | {e['coulomb']:+.2e} | {'yes' if r['ok'] else 'NO'} | {r['fit']:.2f} | "
                      f"{r['missed']} | {r['lost']} | {r['wall']:.0f} |", flush=True)
        finally:
            os.chdir(cwd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
