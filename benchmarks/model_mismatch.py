"""Closed loop with the simulated pendulum *different* from the rig's model (rig.yaml).

The rig's feed-forward, gains and the ``kalman`` observer all use rig.yaml; the lockstep
simulator normally uses the same numbers, which flatters every model-based part.  This
runs the schemes with the simulator's J, b and Ki scaled, so the model is wrong:

    python benchmarks/model_mismatch.py [--scale-J 1.2] [--scale-b 2.0] [--scale-Ki 0.9] [--duration 6]
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.drivers.inproc import InProcessWire  # noqa: E402
from rig.config.load import load_config  # noqa: E402
from rig.control.loop import ControlLoop  # noqa: E402
from rig.runner import rig_filters  # noqa: E402
from rig.sensing import SCHEMES  # noqa: E402
from rig.analysis.stats import steady_state  # noqa: E402
from rig.sim_device.runner import InlineDevice  # noqa: E402


def run_mismatched(cfg, sim_plant):
    """rig.runner's embedded lockstep set-up, but the simulated device gets ``sim_plant``."""
    wire = InProcessWire("mismatch")
    bus = wire.bus(can_filters=rig_filters(cfg))
    InlineDevice(wire, cfg.layout, sim_plant, cfg.sim, "sim", cfg.control.loop.period)
    try:
        return ControlLoop(cfg, bus).run()
    finally:
        bus.shutdown()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale-J", type=float, default=1.2)
    p.add_argument("--scale-b", type=float, default=2.0)
    p.add_argument("--scale-Ki", type=float, default=0.9, help="also scales Kb (same constant in SI)")
    p.add_argument("--duration", type=float, default=6.0)
    a = p.parse_args()
    cfg = load_config().replace(loop={"clock": "sim", "duration": a.duration})
    pl = cfg.plant
    sim_plant = dataclasses.replace(pl, J=pl.J * a.scale_J, b=pl.b * a.scale_b, Ki=pl.Ki * a.scale_Ki,
                                    Kb=pl.Kb * a.scale_Ki)
    print(f"simulated plant: J x{a.scale_J:g}, b x{a.scale_b:g}, Ki = Kb x{a.scale_Ki:g} "
          f"(the rig's model: rig.yaml); {a.duration:g} s lockstep runs")
    print("| scheme | pp vs true θ (%) exact model | pp vs true θ (%) mismatched |")
    print("|---|---|---|")
    for scheme in SCHEMES:
        c = cfg.replace(sensing={"scheme": scheme})
        out = []
        for plant in (pl, sim_plant):
            r = run_mismatched(c, plant)
            s = steady_state(r.records, c.control.loop.settle_time, c.control.trajectory.frequency,
                             c.control.loop.period, c.control.trajectory.amplitude).true
            out.append(f"{s.pp_percent:.4f}" if s and r.exit_code == 0 else f"stopped: {r.reason}")
        print(f"| {scheme} | {out[0]} | {out[1]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
