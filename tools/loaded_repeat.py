"""Run tests N times in a row on a deliberately loaded machine; print how many passed.

    python tools/loaded_repeat.py --n 20 --busy 2 tests/test_fault_rows.py -k killed_rig

Starts ``--busy`` busy-loop processes (one core each), runs ``python -m pytest ARGS`` N times,
stops at nothing (every run counts), kills the busy loops however it ends, and prints
"passed P failed F of N" plus the first failure's last lines. This is how the tests that
must not depend on load are checked (docs/faults.md).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=20)
    p.add_argument("--busy", type=int, default=2, help="busy-loop processes beside the tests")
    p.add_argument("pytest_args", nargs=argparse.REMAINDER)
    args = p.parse_args(argv)
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    passed, failures = 0, []
    t0 = time.perf_counter()
    try:
        for i in range(args.n):
            r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args.pytest_args],
                               cwd=ROOT, capture_output=True, text=True)
            if r.returncode == 0:
                passed += 1
            else:
                failures.append((i + 1, r.stdout[-1500:]))
            print(f"run {i + 1}: {'passed' if r.returncode == 0 else 'FAILED'}", flush=True)
    finally:
        for b in busy:
            b.kill()
            b.wait()
    print(f"loaded ({args.busy} busy loops): passed {passed} failed {len(failures)} of {args.n} "
          f"in {time.perf_counter() - t0:.0f} s: pytest {' '.join(args.pytest_args)}")
    if failures:
        print(f"first failure (run {failures[0][0]}):\n{failures[0][1]}")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())
