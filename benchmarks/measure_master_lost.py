"""Measure the time from a killed rig to 0 V at the simulated amplifier (its master watchdog).

In-process, real clock: the simulated device runs in its own thread on a python-can virtual
bus, the rig's 1 kHz loop in another; at a random instant the rig's bus freezes (nothing
more goes out, as after SIGKILL). Reported per trial, on one clock (perf_counter):

  kill → 0 V          the amplifier's output cut, from the instant of the kill
  last master → 0 V   from the last SYNC/heartbeat the amplifier saw (≥ the timeout by design)
  kill → EMCY seen    the EMCY 0x8130 frame received by a listener on the bus

A real two-process SIGKILL over SocketCAN (vcan0) needs a kernel with CAN (issue 4's VM);
this machine has none, and python-can offers no other loopback-only cross-process bus.

    PYTHONPATH=. python benchmarks/measure_master_lost.py [--trials 30] [--timeout-ms 20]
"""
from __future__ import annotations

import argparse
import random
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.drivers.canopen_ids import EMCY_MASTER_LOST  # noqa: E402
from rig.drivers.profiles.rig_nodes.protocol import load_layout  # noqa: E402
from tests.fault_helpers import RigDiedEarly, kill_rig_and_watch  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=30)
    p.add_argument("--timeout-ms", type=float, default=None,
                   help="amplifier master timeout (default: can.yaml's amplifier_master_timeout_ms)")
    p.add_argument("--seed", type=int, default=1, help="seed of the random kill instants")
    args = p.parse_args(argv)
    timeout = args.timeout_ms if args.timeout_ms is not None else load_layout().spec.amplifier_master_timeout_ms
    rng = random.Random(args.seed)
    rows, retries = [], 0
    while len(rows) < args.trials:
        try:
            got = kill_rig_and_watch(args.timeout_ms, run_s=0.1, extra_s=rng.uniform(0.0, 0.05))
        except RigDiedEarly as exc:
            retries += 1
            print(f"  (retry: {exc})", file=sys.stderr)
            if retries > 3 * args.trials:
                print("the rig keeps stopping by itself before the kill: machine too busy?", file=sys.stderr)
                return 1
            continue
        if got.t_zero is None or got.emcy_code != EMCY_MASTER_LOST or got.applied != 0.0:
            print(f"trial {len(rows) + 1}: the amplifier did NOT cut its output (EMCY {got.emcy_code})")
            return 1
        rows.append(((got.t_zero - got.t_kill) * 1e3, (got.t_zero - got.t_last_master) * 1e3,
                     (got.t_emcy_rx - got.t_kill) * 1e3))
    print(f"master timeout {timeout:g} ms, {len(rows)} kills ({retries} retried: the rig had stopped by itself)")
    for i, name in enumerate(("kill → 0 V", "last master frame → 0 V", "kill → EMCY received")):
        v = sorted(r[i] for r in rows)
        print(f"  {name:<26} min {v[0]:6.3f}  median {statistics.median(v):6.3f}  "
              f"p90 {v[int(0.9 * (len(v) - 1))]:6.3f}  max {v[-1]:6.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
