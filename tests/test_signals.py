"""SIGINT/SIGTERM to a real `rig run` process: safe stop, summary printed, exit 128 + signal.

Lockstep (`--clock sim`), so that nothing but the signal can end the run early on a busy
machine; the handling is the same in real time (the in-process test in test_fault_rows.py
checks the frames of the stop sequence).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_to_rig_process(sig: int, code: int, tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", "--clock", "sim", "--duration", "300",
                             "--quiet"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stderr.readline()            # printed once the signal handlers are in place
        assert "Ctrl-C stops safely" in line, line
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reason = "interrupted (Ctrl-C)" if sig == signal.SIGINT else "stopped by SIGTERM"
    assert proc.returncode == code, (out, err)
    lines = out.splitlines()
    assert lines[0].startswith("rig run: sensing foh, clock sim,") and lines[0].endswith(reason)
    assert "shutdown: amplifier disabled (0 V, controlword shutdown), NMT stop sent" in lines
    assert "Traceback" not in err
