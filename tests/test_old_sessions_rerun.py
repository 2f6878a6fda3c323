"""Sessions written before the hardware-interface refactor (commit 24b0d39, JSON format) still
rerun bit for bit: the filter design, the loop's order of work and the wire are unchanged."""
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
