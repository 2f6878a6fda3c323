"""What `rig report` says about each session beyond its figures (issue 23): the conditions it ran
under, and damage named in one line with the intact ticks still reported."""
from __future__ import annotations

import json
import random
import sys
from pathlib import Path

import pytest

from rig.cli import main
from rig.session.conditions import conditions, damage_line, metadata_damage
from rig.session.damage import record_flip, records
from rig.session.reader import load_session
from tests.test_session import record_session

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def overridden(tmp_path_factory):
    d = tmp_path_factory.mktemp("cond")
    path = d / "j.mcap"
    assert main(["run", "--clock", "sim", "--duration", "0.3", "--sensing", "zoh", "--quiet", "--out", str(path),
                 "--set", "sim.plant.J=0.005", "--set", "sim.faults.drop_rx_rate=0.01"]) == 0
    return path


def test_report_shows_each_sessions_conditions(overridden, tmp_path, capsys) -> None:
    s = load_session(overridden)
    assert main(["report", str(overridden), "-o", str(tmp_path / "r")]) == 0
    md = (tmp_path / "r" / "report.md").read_text()
    (line,) = [x for x in md.splitlines() if x.startswith("  - conditions: ")]
    assert line == f"  - conditions: {conditions(s)}"
    sw = json.loads(s.meta["software"])
    for part in ("--set sim.faults.drop_rx_rate=0.01, sim.plant.J=0.005", "hardware rig_nodes", "iface embedded",
                 "clock sim", f"config `{s.meta['config_dir']}`", f"rig {sw['rig']}",
                 "model plant J=0.0042", "simulated physics differs: sim.plant.J=0.005",
                 "faults drop_rx_rate=0.01, amp_fault_code=8976, corrupt_kind='dlc', seed=0",
                 '"sensing":{"scheme":"zoh"}'):
        assert part in line, part


def test_a_default_session_says_no_overrides_and_no_faults(tmp_path) -> None:
    path = tmp_path / "d.mcap"
    assert main(["run", "--clock", "sim", "--duration", "0.1", "--quiet", "--out", str(path)]) == 0
    line = conditions(load_session(path))
    assert line.startswith("--set none; ") and line.endswith("; faults none") and "differs" not in line


def _corrupt_software_record(src, dst) -> None:
    """The session record's software JSON made invalid: its bytes change, its MCAP record stays whole."""
    data = bytearray(src.read_bytes())
    i = data.index(b'{"git_commit') if b'{"git_commit' in data else data.index(b'{"python"')
    data[i] = ord("x")
    dst.write_bytes(bytes(data))


def test_damaged_metadata_is_one_line_and_the_ticks_are_still_reported(overridden, tmp_path, capsys) -> None:
    bad = tmp_path / "bad.mcap"
    _corrupt_software_record(overridden, bad)
    s, good = load_session(bad), load_session(overridden)
    assert metadata_damage(s) == ["metadata record 'session' field 'software' is not JSON"]
    assert s.n == good.n > 0 and not s.complete                     # every tick intact, the file damaged
    capsys.readouterr()
    assert main(["report", str(bad), "-o", str(tmp_path / "r")]) == 0
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    (err,) = out.err.splitlines()
    assert err == f"rig: {damage_line(s)}"
    assert f"{bad}: damaged: " in err and "field 'software' is not JSON" in err and f"{s.n} intact tick rows" in err
    md = (tmp_path / "r" / "report.md").read_text()
    assert f"| bad (damaged) | zoh | sim | embedded | {good.n} |" in md


def test_a_bit_flip_in_every_record_type_is_named_by_the_report(tmp_path) -> None:
    """One variant per MCAP record type (tools/fuzz.py sessions --report-records runs hundreds)."""
    sys.path.insert(0, str(REPO / "tools"))
    from fuzz_sessions import report_one
    src = tmp_path / "s.mcap"
    record_session(src, duration=0.3, chunk_size=8 * 1024)
    data = src.read_bytes()
    kinds = sorted({op for op, _, _ in records(data)})
    assert len(kinds) >= 12                      # header, schema, channel, metadata, attachment, chunk, indexes, …
    rng = random.Random(23)
    verdicts = {}
    for op in kinds:
        bad = tmp_path / f"bad_{op:02x}.mcap"
        bad.write_bytes(record_flip(data, op, random.Random(rng.randrange(1 << 32))))
        verdicts[op] = report_one(bad, tmp_path / "r")
    assert all(v == "named" for v in verdicts.values()), verdicts
