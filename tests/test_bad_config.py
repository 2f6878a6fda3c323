"""Bad config: one line naming file and field, exit 2, nothing started (no bus, no summary)."""
from __future__ import annotations

import math
import re

import pytest

from rig.cli import main
from rig.sim_device.cli import main as sim_main
from tests.helpers import config_dir_copy


@pytest.mark.parametrize("edit, expect", [
    # out-of-range gains and limits
    ({"control": {"controller": {"gains": [math.nan, 23.0]}}}, r"control\.yaml: controller\.gains\[0\]: must be a finite"),
    ({"control": {"controller": {"gains": [-940.0, 23.0]}}}, r"control\.yaml: controller\.gains\[0\]: must be >= 0, got -940"),
    ({"control": {"safety": {"voltage_limit": math.inf}}}, r"control\.yaml: safety\.voltage_limit: must be a finite"),
    ({"control": {"safety": {"voltage_limit": 40.0}}}, r"control\.yaml: safety\.voltage_limit: 40 V exceeds the amplifier"),
    ({"control": {"safety": {"angle_limit": 4.0}}}, r"control\.yaml: safety\.angle_limit: must be <= 3\.14159, got 4"),
    # rates and timing
    ({"control": {"loop": {"period": 0.5}}}, r"control\.yaml: loop\.period: must be <= 0\.1, got 0\.5"),
    ({"control": {"loop": {"encoder_timeout": 0.002}}}, r"control\.yaml: loop\.encoder_timeout: must be shorter than period"),
    ({"control": {"loop": {"max_missed_in_row": 0}}}, r"control\.yaml: loop\.max_missed_in_row: must be >= 1, got 0"),
    ({"control": {"loop": {"overrun_budget": -1}}}, r"control\.yaml: loop\.overrun_budget: must be >= 0, got -1"),
    ({"control": {"loop": {"overrun_budget": 2.5}}}, r"control\.yaml: loop\.overrun_budget: expected an integer"),
    ({"control": {"loop": {"cpu": "fastest"}}}, r"control\.yaml: loop\.cpu: expected an integer or 'auto', got 'fastest'"),
    ({"control": {"loop": {"cpu": 4096}}}, r"control\.yaml: loop\.cpu: 4096 is not a CPU of this machine"),
    ({"control": {"trajectory": {"frequency": 600.0}}}, r"control\.yaml: trajectory\.frequency: 600 Hz must be below the Nyquist"),
    ({"control": {"sensing": {"filter_cutoff_hz": 800.0}}}, r"control\.yaml: sensing\.filter_cutoff_hz: 800 Hz must be below"),
    # the simulated device and its faults
    ({"sim": {"master_timeout_ms": 0}}, r"sim\.yaml: master_timeout_ms: must be > 0, got 0"),
    ({"sim": {"faults": {"drop_tx_rate": 1.5}}}, r"sim\.yaml: faults\.drop_tx_rate: must be <= 1, got 1\.5"),
    ({"sim": {"faults": {"drop_tx": 0.1}}}, r"sim\.yaml: faults\.drop_tx: unknown key"),
    ({"sim": {"faults": {"corrupt_kind": "bits"}}}, r"sim\.yaml: faults\.corrupt_kind: expected 'dlc', 'payload', 'id' or 'mixed', got 'bits'"),
    ({"sim": {"faults": {"encoder_jitter_s": "lots"}}}, r"sim\.yaml: faults\.encoder_jitter_s: expected a number"),
    ({"sim": {"faults": {"tx_frames": ["sync"]}}}, r"sim\.yaml: faults\.tx_frames\[0\]: expected 'encoder_position', .* or '.*', got 'sync'"),
    ({"can": {"amplifier_master_timeout_ms": 0}}, r"can\.yaml: amplifier_master_timeout_ms: must be >= 1, got 0"),
])
def test_out_of_range_config_is_one_line_exit_2_nothing_started(tmp_path, capsys, edit, expect) -> None:
    d = config_dir_copy(tmp_path, **edit)
    code = main(["run", "--config", str(d), "--clock", "sim", "--duration", "0.1", "--quiet"])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.err.count("\n") == 1 and re.search(expect, captured.err), captured.err
    assert captured.out == "" and "Ctrl-C stops" not in captured.err      # no run, no summary


@pytest.mark.parametrize("value, expect", [("inf", "loop.duration: must be a finite number"),
                                           ("nan", "loop.duration: must be a finite number"),
                                           ("-1", "loop.duration: must be > 0, got -1")])
def test_bad_duration_on_command_line(capsys, value: str, expect: str) -> None:
    assert main(["run", "--clock", "sim", "--duration", value, "--quiet"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1 and expect in captured.err


def test_bad_value_via_python_m_is_one_line_no_traceback() -> None:
    """`python -m rig.cli` runs the module as __main__: its error classes must still be caught."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--clock", "sim", "--duration", "inf", "--quiet"],
                       cwd=root, env=dict(os.environ, PYTHONPATH=str(root)), capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr == "rig: error: command line: loop.duration: must be a finite number, got inf\n", p.stderr


@pytest.mark.parametrize("flags, expect", [
    (["--drop-rx", "2"], "command line: --drop-rx: must be <= 1, got 2"),
    (["--encoder-latency", "-0.001"], "command line: --encoder-latency: must be >= 0, got -0.001"),
    (["--amp-fault-code", "0"], "command line: --amp-fault-code: must be >= 1, got 0"),
    (["--master-timeout", "0"], "command line: --master-timeout: must be > 0, got 0"),
])
def test_sim_device_bad_fault_flags(capsys, flags: list[str], expect: str) -> None:
    # exit 2 before any bus is opened (the iface given does not even exist)
    assert sim_main(["--iface", "nosuchcan9", *flags]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expect in err, err
