"""rig.output's write rule, and every command that writes keeping it (issue 23)."""
from __future__ import annotations

import errno
import hashlib
import os
from pathlib import Path

import pytest

from rig.cli import main
from rig.output import (OutputRefused, check_file, check_folder, is_temp_name, publish, swap_in_folder,
                        temp_folder, write_bytes, write_file)
from tests.test_session import record_session


def _tree(folder: Path) -> dict[str, tuple[str, int]]:
    """Every file under ``folder``: its bytes' digest and inode (what "unchanged" means here)."""
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_ino)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _temps(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if is_temp_name(p.name)]


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("out") / "s.mcap"
    record_session(path, duration=0.5)
    return path


# -- the rule itself --

def test_input_is_refused_by_inode_not_by_name(tmp_path) -> None:
    src = tmp_path / "in.bin"
    src.write_bytes(b"input")
    os.link(src, tmp_path / "link.bin")
    for spelled in (src, tmp_path / "." / "in.bin", tmp_path / "link.bin"):
        with pytest.raises(OutputRefused, match="input.*not even with --force"):
            check_file(spelled, "--out", force=True, inputs=(src,))
    assert src.read_bytes() == b"input"


def test_existing_file_needs_force_and_is_replaced_whole(tmp_path) -> None:
    p = tmp_path / "a.txt"
    p.write_bytes(b"old")
    with pytest.raises(OutputRefused, match=r"a.txt: exists; --out never replaces .*--force"):
        write_bytes(p, b"new", "--out")
    assert p.read_bytes() == b"old"
    write_bytes(p, b"new", "--out", force=True)
    assert p.read_bytes() == b"new" and not _temps(tmp_path)


def test_failed_body_leaves_the_file_and_no_temporary(tmp_path) -> None:
    p = tmp_path / "a.txt"
    p.write_bytes(b"old")
    ino = p.stat().st_ino
    with pytest.raises(KeyboardInterrupt):
        with write_file(p, "--out", force=True) as f:
            f.write(b"half")
            assert len(_temps(tmp_path)) == 1           # written beside it, under a dot name
            raise KeyboardInterrupt
    assert p.read_bytes() == b"old" and p.stat().st_ino == ino and not _temps(tmp_path)


def test_publish_never_replaces_a_file_that_appeared_meanwhile(tmp_path) -> None:
    p = tmp_path / "a.txt"
    with pytest.raises(OutputRefused, match="appeared while it was being written"):
        with write_file(p, "--out") as f:
            f.write(b"mine")
            p.write_bytes(b"theirs")                     # someone else's file, after the check
    assert p.read_bytes() == b"theirs" and not _temps(tmp_path)


def test_folder_outputs(tmp_path) -> None:
    (tmp_path / "file").write_bytes(b"x")
    with pytest.raises(OutputRefused, match="is a file; -o needs a folder"):
        check_folder(tmp_path / "file", "-o", ("report.md",))
    (tmp_path / "d").mkdir()
    check_folder(tmp_path / "d", "-o", ("report.md",))           # empty: fine
    (tmp_path / "d" / "report.md").write_bytes(b"earlier")
    with pytest.raises(OutputRefused, match=r"holds an earlier output \(report.md\); -o replaces it only with --force"):
        check_folder(tmp_path / "d", "-o", ("report.md",))
    check_folder(tmp_path / "d", "-o", ("report.md",), force=True)


def test_swap_in_folder_exchanges_whole_folders(tmp_path) -> None:
    out = tmp_path / "e"
    out.mkdir()
    (out / "old").write_bytes(b"old")
    new = temp_folder(out)
    assert is_temp_name(new.name) and new.parent == tmp_path
    (new / "new").write_bytes(b"new")
    swap_in_folder(new, out)
    assert sorted(os.listdir(out)) == ["new"] and sorted(os.listdir(tmp_path)) == ["e"]


def test_publish_without_force_links_then_unlinks(tmp_path) -> None:
    tmp = tmp_path / ".a.tmp-1"
    tmp.write_bytes(b"x")
    publish(tmp, tmp_path / "a", "--out")
    assert (tmp_path / "a").read_bytes() == b"x" and not tmp.exists()


# -- the commands --

def test_replay_out_never_replaces_its_input(session, tmp_path, capsys) -> None:
    before = _tree(session.parent)
    for extra in ([], ["--force"]):
        for spelled in (str(session), os.path.relpath(session)):
            assert main(["replay", spelled, "--rerun", "--out", spelled, *extra]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4 and all("is this command's input; --out never replaces it" in line for line in err)
    assert _tree(session.parent) == before


def test_replay_out_existing_needs_force(session, tmp_path, capsys) -> None:
    other = tmp_path / "other.mcap"
    other.write_bytes(b"an unrelated file")
    assert main(["replay", str(session), "--rerun", "--out", str(other)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "other.mcap: exists; --out never replaces a file silently (--force" in err
    assert other.read_bytes() == b"an unrelated file"
    assert main(["replay", str(session), "--rerun", "--out", str(other), "--force"]) == 0
    assert other.read_bytes()[:8] == b"\x89MCAP0\r\n" and not _temps(tmp_path)


def test_run_out_existing_needs_force(tmp_path, capsys) -> None:
    out = tmp_path / "s.mcap"
    out.write_bytes(b"keep")
    assert main(["run", "--clock", "sim", "--duration", "0.05", "--quiet", "--out", str(out)]) == 2
    assert "s.mcap: exists; --out never replaces" in capsys.readouterr().err and out.read_bytes() == b"keep"


def test_run_whose_bus_does_not_open_leaves_no_file(tmp_path, monkeypatch, capsys) -> None:
    import can

    def no_socketcan(*args, **kwargs):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    monkeypatch.setattr(can, "Bus", no_socketcan)      # as on this kernel, wherever the test runs
    assert main(["run", "--iface", "vcan0", "--duration", "0.1", "--quiet"]) == 1
    assert "or `rig run` without --iface" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == []          # no sessions/, no file, no temporary
    (tmp_path / "sessions").mkdir()
    (tmp_path / "sessions" / "earlier.mcap").write_bytes(b"earlier")
    before = _tree(tmp_path)
    assert main(["run", "--iface", "vcan0", "--duration", "0.1", "--quiet"]) == 1
    assert _tree(tmp_path) == before


def test_no_can_hint_names_the_command(session, tmp_path, monkeypatch, capsys) -> None:
    import can

    def no_socketcan(*args, **kwargs):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    monkeypatch.setattr(can, "Bus", no_socketcan)
    assert main(["replay", str(session), "--to", "vcan0"]) == 1
    err = capsys.readouterr().err
    assert "`rig replay SESSION.mcap --rerun`" in err and "rig run" not in err
    assert main(["experiment", "table4", "--iface", "vcan0", "--duration", "0.1", "--quiet",
                 "--out", str(tmp_path / "e")]) == 1
    err = capsys.readouterr().err
    assert "or `rig experiment` without --iface" in err and "rig run`" not in err.split("cannot open")[1]


def test_bring_up_stop_keeps_its_session_and_the_report_lists_it(tmp_path, capsys) -> None:
    out = tmp_path / "bu.mcap"
    # a device that never answers: the rig opens the bus, resets the nodes and waits for boot-ups
    assert main(["run", "--clock", "sim", "--duration", "0.5", "--quiet", "--set", "sim.faults.stall_after_s=0",
                 "--set", "loop.startup_timeout=0.2", "--out", str(out)]) != 0
    from rig.session.reader import load_session
    s = load_session(out)
    assert s.n == 0 and s.result["stage"] == "bring-up" and s.events[-1]["kind"] == "stop"
    capsys.readouterr()
    assert main(["report", str(out), "-o", str(tmp_path / "r")]) == 0
    md = (tmp_path / "r" / "report.md").read_text()
    assert f"| bu | foh | sim | embedded | 0 | stopped in bring-up: {s.result['reason']} |" in md
    assert "No session ran its loop: no time plots." in md and not (tmp_path / "r" / "time_plots.png").exists()


def test_failed_experiment_leaves_the_folder_byte_identical(tmp_path, monkeypatch, capsys) -> None:
    out = tmp_path / "reports" / "e"
    assert main(["experiment", "table4", "--duration", "0.3", "--out", str(out), "--quiet"]) == 0
    before = _tree(tmp_path)
    assert len(before) == 6                     # 4 sessions, report.md, time_plots.png
    capsys.readouterr()
    assert main(["experiment", "table4", "--duration", "0.3", "--out", str(out), "--quiet"]) == 2
    assert "holds an earlier output; --out replaces it only with --force" in capsys.readouterr().err
    import can

    def no_socketcan(*args, **kwargs):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    monkeypatch.setattr(can, "Bus", no_socketcan)
    assert main(["experiment", "table4", "--duration", "0.3", "--out", str(out), "--iface", "can0", "--quiet",
                 "--force"]) == 1
    assert f"experiment failed: {out} left as it was" in capsys.readouterr().err
    assert _tree(tmp_path) == before and not _temps(tmp_path)
    monkeypatch.undo()
    assert main(["experiment", "table4", "--duration", "0.3", "--out", str(out), "--quiet", "--force"]) == 0
    after = _tree(tmp_path)
    assert sorted(after) == sorted(before) and all(after[k][1] != before[k][1] for k in after)   # all new files


def test_report_onto_an_existing_file_is_one_line(session, tmp_path, capsys) -> None:
    f = tmp_path / "existing.txt"
    f.write_bytes(b"x")
    assert main(["report", str(session), "-o", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "existing.txt: is a file; -o needs a folder" in err and "Traceback" not in err
    assert main(["report", str(session), "-o", str(tmp_path / "r")]) == 0
    before = _tree(tmp_path / "r")
    assert main(["report", str(session), "-o", str(tmp_path / "r")]) == 2
    assert "-o replaces it only with --force" in capsys.readouterr().err and _tree(tmp_path / "r") == before
    assert main(["report", str(session), "-o", str(tmp_path / "r"), "--force"]) == 0
    assert not _temps(tmp_path)


def test_report_never_replaces_a_session_given(tmp_path, capsys) -> None:
    r = tmp_path / "r"
    r.mkdir()
    record_session(r / "report.md", duration=0.2)         # a session named like the report (odd, but legal)
    before = _tree(r)
    assert main(["report", str(r / "report.md"), "-o", str(r), "--force"]) == 2
    assert "is this command's input" in capsys.readouterr().err and _tree(r) == before


def test_a_session_whose_name_is_taken_while_it_runs_is_kept_beside_it(tmp_path) -> None:
    from rig.commands.run import execute
    from rig.session.reader import load_session
    from rig.session.writer import SessionWriter
    from tests.helpers import lockstep_config
    cfg = lockstep_config(duration=0.2)
    out = tmp_path / "s.mcap"
    writer = SessionWriter(out, cfg)
    try:
        out.write_bytes(b"someone else's")              # after the check, before the rename
        execute(cfg, None, quiet=True, sink=writer)
    finally:
        writer.close()
    assert out.read_bytes() == b"someone else's"
    assert writer.path == tmp_path / "s.1.mcap" and load_session(writer.path).n == 200
    assert not _temps(tmp_path)


def test_sim_device_without_can_does_not_suggest_its_own_iface_flag(monkeypatch, capsys) -> None:
    import can
    from rig.sim_device.cli import main as sim_device

    def no_socketcan(*args, **kwargs):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
    monkeypatch.setattr(can, "Bus", no_socketcan)
    assert sim_device(["--iface", "vcan0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "this kernel has no SocketCAN" in err
    assert err.rstrip().endswith("`rig run` (no --iface) runs this simulated device inside rig")
