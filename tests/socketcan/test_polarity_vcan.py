"""Polarity over a kernel CAN bus (vcan0), two processes, in the vcan VM (issue 24 items 3 and 4).

    bash .ci/socketcan tests/socketcan/test_polarity_vcan.py

`sim-device` (its encoder mounted reversed by sim.yaml's ``encoder_mounting``) in its own
interpreter, `rig run` as `python -m rig.cli` in another, lockstep: the bring-up direction check
runs on the simulated physics through the real frames. A reversed mounting is refused before the
first control tick (exit 1, the polarity line); with rig.yaml's ``encoder.direction: -1`` the same
run prints the embedded normal mounting's peak-to-peak and RMS lines, for both profiles.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from rig import runner
from rig.analysis.summary import format_summary
from rig.config.load import load_config
from tests.helpers import config_dir_copy
from tests.socketcan.test_two_process import _summary_lines, wait_started

pytestmark = pytest.mark.socketcan

ROOT = Path(__file__).resolve().parents[2]
IFACE = "vcan0"
RUN_TIMEOUT = 300.0
GUEST_LOOP = {"startup_timeout": 60.0, "lockstep_timeout": 30.0}
REVERSED = "polarity reversed: the encoder counted -3 for a +2 V pulse; set encoder.direction: -1"


class SimDevice:
    """`sim-device --hardware NAME` in its own interpreter, its output collected by reader threads."""

    def __init__(self, hardware: str, config: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.sim_device.cli", "--iface", IFACE, "--hardware", hardware,
             "--clock", "sim", "--config", str(config)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._serving = threading.Event()
        self._readers = [threading.Thread(target=self._read, args=(s,), daemon=True)
                         for s in (self.proc.stdout, self.proc.stderr)]
        for r in self._readers:
            r.start()
        wait_started(self._serving.wait, self.proc.pid, lambda: self.proc.poll() is None,
                     f"sim-device did not start serving: {self.output}")

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))
            if "serving on" in line:
                self._serving.set()
        self._serving.set()

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout=RUN_TIMEOUT)
        for r in self._readers:
            r.join(timeout=5.0)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _config(tmp_path: Path, hardware: str, mounting: str, direction: int) -> Path:
    edits: dict = {"control": {"loop": GUEST_LOOP}, "sim": {"encoder_mounting": mounting},
                   "rig": {"encoder": {"direction": direction}}}
    if hardware == "cia402":
        edits["cia402"] = {"sdo_timeout_s": 5.0}
    return config_dir_copy(tmp_path / f"{mounting}{direction}", **edits)


def _two_process(config: Path, hardware: str) -> subprocess.CompletedProcess:
    dev = SimDevice(hardware, config)
    try:
        proc = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--iface", IFACE, "--hardware", hardware,
                               "--clock", "sim", "--duration", "3", "--config", str(config), "--quiet", "--no-log"],
                              cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT)
        assert dev.stop() == 0, dev.output
        return proc
    finally:
        dev.kill()


@pytest.mark.parametrize("hardware", ["rig_nodes", "cia402"])
def test_a_reversed_mounting_is_refused_and_direction_minus_one_runs_the_normal_numbers(tmp_path, hardware) -> None:
    refused = _two_process(_config(tmp_path, hardware, "reversed", 1), hardware)
    out = refused.stdout + refused.stderr
    assert refused.returncode == 1, out
    assert REVERSED in out and "0 ticks (0.000 s of 3.000 s)" in out and "angle limit" not in out, out
    assert "Traceback" not in out
    config = _config(tmp_path, hardware, "reversed", -1)
    flipped = _two_process(config, hardware)
    assert flipped.returncode == 0, flipped.stdout + flipped.stderr
    normal = load_config(_config(tmp_path, hardware, "normal", 1)).with_hardware(hardware) \
        .replace(loop={"clock": "sim", "duration": 3.0})
    embedded = format_summary(runner.run(normal), normal)
    two, one = _summary_lines(flipped.stdout), _summary_lines(embedded)
    print(f"two-process, reversed, direction -1:\n{flipped.stdout}\nembedded, normal:\n{embedded}")
    assert "peak-to-peak" in one["tracking error vs encoder"] and "RMS" in one["tracking error vs true"]
    for key in ("tracking error vs encoder", "tracking error vs true"):
        assert two[key] == one[key]
