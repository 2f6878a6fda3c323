"""The master heartbeat on wall time on a kernel CAN bus (vcan0), in the vcan VM (issue 24 item 5).

    ../shared/vcan-vm/run-in-vcan-vm.sh .venv/bin/python -m pytest -m socketcan tests/socketcan/test_wall_heartbeat.py

`sim-device --hardware cia402` in its own interpreter, its drive's heartbeat consumer counting wall
time (sim.yaml master_heartbeat_clock: wall) as a real drive's does: consumer time 300 ms, master
heartbeat 50 ms, and every SYNC taking the device 20 ms of wall time (sim.yaml sync_delay_s), so the
lockstep run goes about 20 times slower than real time. Timed in ticks, the heartbeat would come every
50 ticks = 1 s of wall time and the drive would drop out after 15 ticks (the embedded run shows it);
sent by the kernel's broadcast manager every 50 ms of wall time, the run completes.
"""
from __future__ import annotations

import re

import pytest

from rig import runner
from rig.config.load import load_config
from tests.socketcan.test_cia402 import _config, _rig_cli, device  # noqa: F401 - the fixture

pytestmark = pytest.mark.socketcan

SLOW = {"master_heartbeat_clock": "wall", "sync_delay_s": 0.02}
# zero: preset: the bring-up needs no rest watch (500 SYNCs, 10 s at 20 ms each); not this test's subject
HEARTBEAT = {"master_heartbeat_ms": 50, "drive": {"consumer_timeout_ms": 300}, "encoder": {"zero": "preset"}}


def test_a_lockstep_run_slower_than_real_time_keeps_a_wall_time_consumer(tmp_path, device) -> None:  # noqa: F811
    config = _config(tmp_path, **HEARTBEAT)
    import yaml
    sim = config / "sim.yaml"
    sim.write_text(yaml.safe_dump({**yaml.safe_load(sim.read_text()), **SLOW}, sort_keys=False))
    # the embedded device, heartbeat on simulated ticks: the wall-time consumer trips
    cfg = load_config(config).with_hardware("cia402").replace(loop={"clock": "sim", "duration": 0.5})
    embedded = runner.run(cfg)
    assert embedded.exit_code == 1 and embedded.counters.ticks < 50, embedded.reason
    # on vcan0: the bus's periodic heartbeat keeps the drive
    dev = device("sim", config)
    proc = _rig_cli(config, "0.5")
    assert proc.returncode == 0, proc.stdout + proc.stderr + dev.output
    first = proc.stdout.splitlines()[0]
    assert "500 ticks (0.500 s of 0.500 s)" in first and "completed" in first, first
    wall = float(re.search(r" in ([0-9.]+) s wall", first).group(1))
    assert wall > 5.0, first                      # 500 SYNCs × 20 ms: slower than real time
    # the drive never lost the master during the run: an EMCY 0x8130 would have stopped it (exit 1). Its
    # consumer does trip 300 ms after the rig has gone, as a real drive's does (CiA 301: the consumer
    # watches in every NMT state), so the device's own output is not read for it.
    assert "0x8130" not in proc.stdout + proc.stderr, proc.stdout + proc.stderr
    assert dev.stop() == 0, dev.output
