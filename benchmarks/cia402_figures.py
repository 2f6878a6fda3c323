"""Figures of the cia402 profile, measured with lockstep runs on the embedded device.

    python benchmarks/cia402_figures.py modes [--duration 10]   # peak-to-peak per sensing scheme and drive set-up
    python benchmarks/cia402_figures.py speed [--runs 5]        # lockstep ticks/s, rig_nodes vs cia402, interleaved

``modes`` runs each scheme under: the default profile; cia402 voltage mode with the asynchronous
RPDO (255, the shipped default: the same physics); the synchronous RPDO (1: applied at the next
SYNC, one period more delay); cyclic synchronous torque (10) with each RPDO type. It prints the
tracking-error peak-to-peak (% of the 0.2 rad amplitude) vs the encoder and vs the true angle.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rig.config.load import load_config  # noqa: E402
from rig.runner import run  # noqa: E402
from rig.analysis.summary import format_summary  # noqa: E402
from tests.helpers import config_dir_copy  # noqa: E402

SCHEMES = ("zoh", "foh", "zoh+filter", "foh+filter")
SETUPS = (("rig_nodes", {}), ("cia402 voltage, RPDO 255", {}),
          ("cia402 voltage, RPDO 1", {"drive": {"rpdo_transmission": 1}}),
          ("cia402 torque, RPDO 255", {"drive": {"operation": "torque"}}),
          ("cia402 torque, RPDO 1", {"drive": {"operation": "torque", "rpdo_transmission": 1}}))


def _p2p(summary: str) -> tuple[str, str]:
    out = []
    for key in ("vs encoder", "vs true"):
        line = next(ln for ln in summary.splitlines() if key in ln and "peak-to-peak" in ln)
        out.append(line.split("peak-to-peak")[1].split("%")[0].strip())
    return out[0], out[1]


def modes(duration: float) -> None:
    print(f"lockstep, {duration:g} s per run; tracking error peak-to-peak, % of 0.2 rad (vs encoder / vs true θ)")
    print(f"{'set-up':28s}" + "".join(f"{s:>22s}" for s in SCHEMES))
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, edits) in enumerate(SETUPS):
            base = load_config(config_dir_copy(Path(tmp) / str(i), cia402=edits) if edits else None)
            cfg0 = base if name == "rig_nodes" else base.with_hardware("cia402")
            row = f"{name:28s}"
            for scheme in SCHEMES:
                # from rest at t = 0, as Table 3 (rig study): no bring-up direction check
                cfg = cfg0.replace(loop={"clock": "sim", "duration": duration}, sensing={"scheme": scheme},
                                   direction_check={"enabled": False})
                result = run(cfg)
                if result.exit_code != 0:
                    row += f"{'stop: ' + result.reason[:14]:>22s}"
                    continue
                enc, true = _p2p(format_summary(result, cfg))
                row += f"{enc + ' / ' + true:>22s}"
            print(row, flush=True)


def speed(runs: int, duration: float) -> None:
    # the loop's speed alone: no bring-up direction check before it
    base = load_config().replace(loop={"clock": "sim", "duration": duration}, direction_check={"enabled": False})
    cfgs = {"rig_nodes": base, "cia402": base.with_hardware("cia402").replace(loop={"clock": "sim",
                                                                                     "duration": duration})}
    times: dict[str, list[float]] = {k: [] for k in cfgs}
    for _ in range(runs):
        for name, cfg in cfgs.items():
            t0 = time.perf_counter()
            result = run(cfg)
            times[name].append(time.perf_counter() - t0)
            assert result.exit_code == 0, result.reason
    n = round(duration / base.control.loop.period)
    for name, v in times.items():
        med = statistics.median(v)
        print(f"{name:10s} median {med:.3f} s for {n} lockstep ticks = {n / med:,.0f} ticks/s "
              f"({runs} interleaved runs, bring-up included: {', '.join(f'{x:.3f}' for x in v)})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("modes", "speed"))
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--runs", type=int, default=5)
    a = p.parse_args(argv)
    if a.what == "modes":
        modes(a.duration)
    else:
        speed(a.runs, a.duration)
    return 0


if __name__ == "__main__":
    sys.exit(main())
