"""Sessions recorded by earlier code still rerun bit for bit: the JSON-format sessions of commit
24b0d39 (before the hardware-interface refactor), and the golden sessions recorded once with the
bring-up direction check (issue 24), whose rerun goes through the check again."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from rig.cli import main

DATA = Path(__file__).resolve().parent / "data"


@pytest.mark.parametrize("name", ["old_session_24b0d39_zoh+filter.mcap", "old_session_24b0d39_edge.mcap"])
def test_an_old_session_reruns_identically(tmp_path, capsys, name: str) -> None:
    path = tmp_path / name
    shutil.copy(DATA / name, path)
    code = main(["replay", str(path), "--rerun"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert f"rerun of {path}: identical — 1000 ticks" in out.out + out.err


@pytest.mark.parametrize("name", ["session_2026-12-22_foh_direction_check.mcap",
                                  "session_2026-12-22_cia402_direction_check.mcap"])
def test_a_golden_session_with_the_direction_check_reruns_identically(tmp_path, capsys, name: str) -> None:
    """The golden sessions recorded once with the bring-up direction check on (`rig run --clock sim
    --sensing foh [--hardware cia402] --duration 1`, 2026-12-22): the check is in the session, and a
    rerun goes through it again frame for frame before the loop's 1000 ticks."""
    import json

    from rig.session.reader import load_session
    path = tmp_path / name
    shutil.copy(DATA / name, path)
    check = json.loads(load_session(path).result["direction_check"])
    assert check["outcome"] == "expected" and check["counts"] > 0, check
    code = main(["replay", str(path), "--rerun"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert f"rerun of {path}: identical — 1000 ticks" in out.out + out.err
