"""Identification accuracy over random plants (docs/identify.md's table).

Each plant: Table 1 parameters within ±30 %, friction c in [0, 0.2·b0·max|V_d|] (seed 0: c = 0),
the simulator's plant (rig.sim_device.plant.make_plant with friction) under a chirp whose amplitude
is adapted into the upper half of the window below 0.6 × safety.angle_limit, quantised at 4000
counts/rev (floor), then rig.analysis.identify. The draw is tests/test_identify.py's.

    .venv/bin/python benchmarks/identify_accuracy.py [--seeds 0 1 2 3 4 5] [--boot 12] [--duration 14]
"""
from __future__ import annotations

import argparse
import math
import random
import time

import numpy as np

from rig.analysis.identify import Model, adapt_amplitude, excitation, fit_percent, identify, simulate
from rig.config.load import load_config
from rig.plant import PendulumParams
from rig.sim_device.plant import make_plant

DT = 1e-3
RAD_PER_COUNT = 2.0 * math.pi / 4000


def draw(seed: int) -> tuple[PendulumParams, float]:
    rng = random.Random(seed)
    base = PendulumParams()
    params = PendulumParams(**{k: getattr(base, k) * rng.uniform(0.7, 1.3) for k in ("m", "l", "J", "Ra", "Kb", "Ki", "b")})
    traj = load_config().control.trajectory
    w = 2.0 * math.pi * traj.frequency
    vd_max = traj.amplitude * abs(complex(base.stiffness - w * w, base.damping * w)) / base.gain
    c = 0.0 if seed == 0 else rng.uniform(0.0, 0.2 * base.gain * vd_max)
    return params, c


def measure(params: PendulumParams, c: float, u: np.ndarray) -> np.ndarray:
    plant = make_plant(params, False, c * params.J)
    theta = omega = 0.0
    y = np.empty(len(u))
    for k, v in enumerate(u.tolist()):
        y[k] = math.floor(theta / RAD_PER_COUNT) * RAD_PER_COUNT
        theta, omega = plant.step(theta, omega, v, DT)
    return y


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(6)))
    ap.add_argument("--boot", type=int, default=12)
    ap.add_argument("--duration", type=float, default=14.0)
    args = ap.parse_args()
    window = 0.6 * load_config().control.safety.angle_limit / RAD_PER_COUNT
    print("| seed | c (rad/s²) | A (V) | counts | a1 err | a2 err | b0 err | c err | z a1, a2, b0, c | fit % | "
          "true-plant fit % | CPU s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    inside = total = 0
    worst: dict[str, float] = {}
    for seed in args.seeds:
        params, c = draw(seed)
        shape = excitation("chirp", args.duration, DT, 1.0, seed=seed)
        amp, trials = adapt_amplitude(lambda a: float(np.max(np.abs(measure(params, c, a * shape)))) / RAD_PER_COUNT,
                                      0.2, 10.0, max(50.0, 0.5 * window), window)
        u = amp * shape
        y = measure(params, c, u)
        t0 = time.process_time()
        r = identify(y, u, DT, n_boot=args.boot, seed=seed)
        cpu = time.process_time() - t0
        true = {"a1": params.stiffness, "a2": params.damping, "b0": params.gain, "coulomb": c}
        got = r.fit.model.as_dict()
        rel = {k: (got[k] - v) / v if v else got[k] - v for k, v in true.items()}
        z = {k: abs(got[k] - v) / r.stderr[k] for k, v in true.items() if v}    # c = 0 lies on its bound
        inside += sum(x <= 3.0 for x in z.values())
        total += len(z)
        for k, x in z.items():
            worst[k] = max(worst.get(k, 0.0), x)
        n = r.n_estimation
        ts = simulate(Model(**true), 0.0, 0.0, u, DT)
        tf = fit_percent(y[n:], ts[n:] + np.mean(y[:n] - ts[:n]))
        print(f"| {seed} | {c:.3f} | {amp:.3g} | {trials[-1][1]:.0f} | {rel['a1']:+.2e} | {rel['a2']:+.2e} | "
              f"{rel['b0']:+.2e} | {rel['coulomb']:+.2e}{'' if c else ' (abs)'} | {', '.join(f'{x:.1f}' for x in z.values())} | {r.fit_percent:.2f} | "
              f"{tf:.2f} | {cpu:.0f} |", flush=True)
    print(f"\ncoverage: {inside} of {total} true values ({100.0 * inside / total:.0f} %) within 3 bootstrap standard "
          f"errors ({r.bootstrap} bootstrap, {args.boot} replicates); largest z: "
          + ", ".join(f"{k} {x:.1f}" for k, x in worst.items()))


if __name__ == "__main__":
    main()
