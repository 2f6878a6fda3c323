"""`rig experiment table4` with Coulomb friction in the simulated pendulum (docs/paper.md, issue 25).

`rig experiment` takes no ``--set``; a config folder does it, as a lab would: ``rig init DIR`` copies
the packaged configs and the experiment (whose ``config`` then points at DIR), sim.yaml's
``plant.coulomb`` is set to each friction torque (N·m; the simulator's only, the rig's model has
no friction), and ``rig experiment DIR/table4.yaml`` runs the four schemes in lockstep, each
logged. The figures are read back from the sessions by the report's own code
(rig.session.report.session_figures) and printed beside the paper's Tables 3 and 4:

    .venv/bin/python benchmarks/table4_friction.py [--coulomb 0 0.002 0.005 0.01] [--duration 10]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import re
import sys
import tempfile
from pathlib import Path

COULOMB_LINE = re.compile(r"(^plant: \{.*coulomb: )0\.0(\}.*)$", re.MULTILINE)


def experiment(coulomb: float, work: Path, duration: float) -> dict[str, tuple[float, float, int]]:
    """{scheme: (pp % vs encoder, pp % vs true θ, lost frames)} of one experiment with ``coulomb`` N·m."""
    from rig.cli import main
    from rig.session.reader import load_session
    from rig.session.report import session_figures
    cfg = work / f"cfg-{coulomb:g}"
    out = work / f"out-{coulomb:g}"
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        if main(["init", str(cfg)]) != 0:
            raise SystemExit(f"rig init failed: {sink.getvalue()}")
        sim = cfg / "sim.yaml"
        text, n = COULOMB_LINE.subn(rf"\g<1>{coulomb!r}\g<2>", sim.read_text(encoding="utf-8"))
        if n != 1:
            raise SystemExit(f"{sim}: no `plant: {{… coulomb: 0.0}}` line to edit")
        sim.write_text(text, encoding="utf-8")
        code = main(["experiment", str(cfg / "table4.yaml"), "--out", str(out), "--duration", repr(duration),
                     "--quiet"])
    if code != 0:
        raise SystemExit(f"rig experiment exited {code}: {sink.getvalue()}")
    rows = {}
    for path in sorted((out / "sessions").glob("*.mcap")):
        s = load_session(path)
        if float(s.config["sim"]["plant"]["coulomb"]) != coulomb:
            raise SystemExit(f"{path}: ran with coulomb {s.config['sim']['plant']['coulomb']}, not {coulomb}")
        f = session_figures(s)
        rows[s.scheme] = (f.encoder.pp_percent, f.true.pp_percent, f.lost_frames)
    return rows


def main() -> int:
    from rig.session.report import PAPER_TABLE3, PAPER_TABLE4
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--coulomb", type=float, nargs="+", default=[0.0, 0.002, 0.005, 0.01], metavar="NM")
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        results = {c: experiment(c, Path(tmp), args.duration) for c in args.coulomb}
    schemes = list(next(iter(results.values())))
    head = " | ".join(f"{c:g} N·m" for c in args.coulomb)
    print(f"peak-to-peak tracking error, % of 0.2 rad: vs encoder / vs true θ; {args.duration:g} s lockstep sessions")
    print()
    print(f"| scheme | {head} | paper T3 (sim) | paper T4 (exp) |")
    print("|---|" + "---|" * len(args.coulomb) + "---|---|")
    for s in schemes:
        cells = " | ".join(f"{results[c][s][0]:.4f} / {results[c][s][1]:.4f}" for c in args.coulomb)
        print(f"| {s} | {cells} | {PAPER_TABLE3.get(s, float('nan')):.4f} | {PAPER_TABLE4.get(s, float('nan')):.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
