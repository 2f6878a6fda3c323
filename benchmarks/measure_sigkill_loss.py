"""Measure how many ticks of data a SIGKILL of `rig run --out` loses in the MCAP session file.

Real clock (1 kHz), embedded simulated device: start `rig run --out F`, wait for its start
line, SIGKILL it a random 1.5–4 s later, read F with the session reader (tear-tolerant)
and compare its tick rows with the ticks the loop had run at the kill: the SYNC frames in
the file, plus the wall time from the last of them to the kill at 1 kHz (the session logs
real-clock frames at their wall time). Needs the MCAP session writer (rig/session).

    PYTHONPATH=. python benchmarks/measure_sigkill_loss.py [--trials 10]
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def one_kill(path: Path, wait_s: float) -> tuple[int, int] | None:
    """(ticks run at the kill, ticks in the file), or None if the run ended by itself first."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", "--clock", "real", "--duration", "60",
                             "--quiet", "--out", str(path)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()
        if "Ctrl-C stops" not in line:
            raise SystemExit(f"unexpected start line: {line!r}")
        time.sleep(wait_s)
        if proc.poll() is not None:
            return None
        proc.send_signal(signal.SIGKILL)
        t_kill_ns = time.time_ns()
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    from rig.session.reader import load_session
    session = load_session(path, frames=True)
    syncs = [f for f in session.frames if f.tx and f.name == "sync"]
    ran = len(syncs) + round((t_kill_ns - syncs[-1].log_time) / 1e6)
    return ran, session.n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    try:
        import rig.session.reader  # noqa: F401
    except ImportError:
        print("measure_sigkill_loss: needs the MCAP session writer/reader (rig/session)", file=sys.stderr)
        return 2
    rng = random.Random(args.seed)
    lost, kept = [], []
    with tempfile.TemporaryDirectory() as tmp:
        while len(lost) < args.trials:
            got = one_kill(Path(tmp) / f"kill{len(lost)}.mcap", rng.uniform(1.5, 4.0))
            if got is None:
                print("  (the run stopped by itself before the kill; again)", file=sys.stderr)
                continue
            ran, in_file = got
            lost.append(ran - in_file)
            kept.append(in_file)
            print(f"  killed after ~{ran} ticks: {in_file} in the file, {ran - in_file} lost")
    print(f"SIGKILL loses (real clock, {len(lost)} kills): median {statistics.median(lost):.0f} ticks, "
          f"min {min(lost)}, max {max(lost)} (1 tick = 1 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
