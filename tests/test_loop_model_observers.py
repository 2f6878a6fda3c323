"""The start-up stability check for the two schemes beyond the paper (rig/analysis/margins.py).

kalman: the loop model is exact. Checked two ways: (1) the growth rate of the noise-free linear
loop built from the very objects the rig runs (KalmanSensing, LinearPlant) equals the model's
largest |pole|; (2) lockstep runs of the whole rig (simulated device, quantised encoder, the 10 V
clamp) on either side of the model's stability boundary: inside it the command settles off the
rail, outside it the loop diverges until the clamp holds it at the rail.
edge: no linear model; the check uses the ZOH loop, exact for foh_lead = 0 because the edge
estimate at the sample instant lies in the sample's count cell (checked here tick by tick).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from rig import runner
from rig.analysis.stability import stability_problem
from rig.config.load import load_config
from rig.control.loop import EXIT_OK
from rig.sensing import make_sensing
from rig.sim_device.plant import LinearPlant
from rig.analysis.margins import closed_loop_poles

K1 = 940.51


def _kalman(k2: float):
    return load_config().replace(sensing={"scheme": "kalman"}, controller={"gains": [K1, k2]})


def _boundary_k2() -> float:
    """The K2 (at K1 = 940.51) where the kalman loop's largest |pole| crosses 1, by bisection."""
    lo, hi = 23.0, 600.0
    assert max(abs(closed_loop_poles(_kalman(lo)))) < 1 < max(abs(closed_loop_poles(_kalman(hi))))
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if max(abs(closed_loop_poles(_kalman(mid)))) < 1 else (lo, mid)
    return lo


def _growth_rate(cfg, ticks: int = 4000) -> float:
    """Per-tick growth of the noise-free loop: plant stepped by LinearPlant, the rig's own
    KalmanSensing object, V = -K1·sensed - K2·velocity, the observer told V (no quantiser, no clamp)."""
    c = cfg.control
    T = c.loop.period
    s = make_sensing("kalman", T, c.sensing.sensing_config(), resolution=cfg.rad_per_count, plant=cfg.plant)
    s._c0 = 0.0                               # the cell-centre offset is a constant: outside the loop
    plant = LinearPlant(cfg.plant)
    k1, k2 = c.controller.gains
    th, om = 1e-3, 0.0
    s.reset(0.0)
    logs = []
    for _ in range(ticks):
        sensed = s.update(th)
        v = -k1 * sensed - k2 * s.velocity
        s.command(v)
        th, om = plant.step(th, om, v, T)
        # the loop is linear: rescale its whole state each tick and add up the log growth
        n = math.sqrt(th * th + (om * T) ** 2 + s._th ** 2 + (s._om * T) ** 2 + s._d ** 2 + s._u ** 2)
        th, om, s._th, s._om, s._d, s._u = th / n, om / n, s._th / n, s._om / n, s._d / n, s._u / n
        logs.append(math.log(n))
    late = logs[ticks // 2:]                    # past the transients: the slowest mode alone
    return math.exp(sum(late) / len(late))


@pytest.mark.parametrize("k2", [23.028, 150.0, 265.0, 400.0])
def test_kalman_model_poles_are_the_growth_rate_of_the_rigs_own_objects(k2: float) -> None:
    cfg = _kalman(k2)
    r = float(max(abs(closed_loop_poles(cfg))))
    assert _growth_rate(cfg) == pytest.approx(r, rel=2e-3), r


def _rail_fraction(cfg) -> tuple[int, float]:
    result = runner.run(cfg.replace(loop={"clock": "sim", "duration": 2.0}))
    v = result.records["v_a"]
    late = np.abs(v[len(v) // 2:])
    return result.exit_code, float(np.mean(late >= 0.999 * cfg.control.safety.voltage_limit))


def test_kalman_lockstep_settles_inside_the_model_boundary_and_diverges_outside() -> None:
    k2 = _boundary_k2()
    inside, outside = _kalman(0.9 * k2), _kalman(1.1 * k2)
    assert stability_problem(inside) is None
    assert "unstable" in stability_problem(outside)[1]
    code, rail = _rail_fraction(inside)
    assert code == EXIT_OK and rail < 0.05, rail           # settled: the command off the rail
    code, rail = _rail_fraction(outside)
    assert rail > 0.25, rail                               # diverged until the clamp holds it


def test_edge_with_no_lead_is_the_zoh_loop_plus_less_than_a_count() -> None:
    """The fact the edge check rests on: at every tick its sensed angle lies in the count cell."""
    cfg = load_config().replace(loop={"clock": "sim", "duration": 2.0}, sensing={"scheme": "edge", "foh_lead": 0.0})
    rec = runner.run(cfg).records
    res = cfg.rad_per_count
    off = rec["sensed"] - rec["theta_raw"]                  # floor quantiser: the cell is [raw, raw + res]
    assert np.all(off >= -1e-12) and np.all(off <= res + 1e-12)
    assert np.ptp(off) > 0.5 * res                          # and it does move inside the cell
    assert stability_problem(cfg.replace(controller={"gains": [K1, 600.0]})) is not None
