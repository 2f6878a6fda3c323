"""A regular (non-editable) install works from any directory, and configs are chosen explicitly.

The install test builds a wheel from a copy of the checkout and installs it into a fresh venv
under the temporary directory, then runs the entry points from there, so the checkout's own
folders cannot mask a packaging fault. It needs no network: the build runs without isolation
(setuptools and wheel come from the test extra) and the fresh venv borrows the test venv's
installed dependencies through a .pth file, installing only rig itself (``--no-deps``).
"""
from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from rig.cli import main
from rig.config.load import load_config
from rig.configs import CONFIG_DIR
from rig.session.experiment import config_dir, load_experiment

REPO = Path(__file__).resolve().parents[1]
SKIP_ANYWHERE = {".git", ".venv", "__pycache__", ".pytest_cache"}
SKIP_AT_ROOT = {"build", "sessions", "reports", "study"}     # a user's outputs in the checkout


def _copy_source(dst: Path) -> Path:
    def ignore(directory: str, names: list[str]) -> set[str]:
        root = Path(directory) == REPO
        return {n for n in names if n in SKIP_ANYWHERE or (root and n in SKIP_AT_ROOT)
                or n.endswith((".egg-info", ".mcap"))}
    shutil.copytree(REPO, dst, ignore=ignore)
    return dst


def _fresh_venv(path: Path) -> Path:
    """A venv without pip or packages of its own; the test venv's site-packages are visible through
    a .pth (a plain path entry: its editable-install hook for rig is not run)."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(path)], check=True)
    py = path / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    (Path(purelib) / "test-venv-deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return py


def _run(cmd: list[str], cwd: Path, timeout: float = 60) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["HOME"] = str(cwd)            # no ~/.canrc of the user's
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def _ok(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 0, f"{res.args}: exit {res.returncode}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    return res.stdout


def test_wheel_installs_into_a_fresh_venv_and_runs_from_tmp(tmp_path) -> None:
    src = _copy_source(tmp_path / "src")
    wheels = tmp_path / "wheels"
    _ok(_run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
              "-w", str(wheels), str(src)], tmp_path, timeout=120))
    (wheel,) = wheels.glob("rig-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {"rig", wheel.name.split("-py")[0] + ".dist-info"}, f"top-level entries in the wheel: {top}"
    for f in ("control.yaml", "rig.yaml", "can.yaml", "sim.yaml", "table4.yaml"):
        assert f"rig/configs/{f}" in names
    # every module of the source tree is in the wheel (a new subpackage missing from pyproject's list is not)
    for folder, package in (("rig", "rig"), ("drivers", "rig/drivers"), ("sim_device", "rig/sim_device")):
        for py in (src / folder).rglob("*.py"):
            assert f"{package}/{py.relative_to(src / folder).as_posix()}" in names, f"{py} is not in the wheel"

    py = _fresh_venv(tmp_path / "venv")
    _ok(_run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-index", "--force-reinstall", str(wheel)],
             tmp_path, timeout=120))
    work = tmp_path / "work"
    work.mkdir()
    (work / "configs").mkdir()            # a ./configs in the cwd must not be picked up
    (work / "configs" / "control.yaml").write_text("loop: {period: not-a-number}\n")
    where = _ok(_run([str(py), "-c", "import rig, rig.configs; print(rig.__file__); print(rig.configs.CONFIG_DIR)"],
                     work)).split()
    venv = str(tmp_path / "venv")
    assert where[0].startswith(venv) and where[1].startswith(venv), f"rig imported from outside the venv: {where}"
    packaged = Path(where[1])
    bin_dir = tmp_path / "venv" / "bin"

    out = _ok(_run([str(bin_dir / "rig"), "run", "--clock", "sim", "--duration", "1", "--no-log", "--quiet"], work))
    assert "completed" in out and f"config: {packaged} (the packaged defaults)" in out

    out = _ok(_run([str(bin_dir / "rig"), "experiment", str(packaged / "table4.yaml"), "--duration", "2.5",
                    "--out", str(tmp_path / "exp"), "--quiet"], work))
    assert f"config {packaged} (the packaged defaults)" in out
    assert (tmp_path / "exp" / "report.md").is_file() and len(list((tmp_path / "exp" / "sessions").glob("*.mcap"))) == 4

    out = _ok(_run([str(bin_dir / "rig"), "study", "--no-sweeps", "--out", str(tmp_path / "study")], work,
                   timeout=120))          # the sweeps too: tests/test_readme.py runs the README's `rig study`
    assert (tmp_path / "study" / "study.md").is_file() and (tmp_path / "study" / "fig3.png").is_file()

    out = _ok(_run([str(bin_dir / "sim-device"), "--help"], work))
    assert "usage: sim-device" in out

    _ok(_run([str(bin_dir / "rig"), "init", str(tmp_path / "mine")], work))
    out = _ok(_run([str(bin_dir / "rig"), "gains", "--config", str(tmp_path / "mine")], work))
    assert "K = [" in out


def test_regular_pip_install_of_the_checkout(tmp_path) -> None:
    """`pip install <checkout>` (non-editable), then a command from another directory."""
    src = _copy_source(tmp_path / "src")
    py = _fresh_venv(tmp_path / "venv")
    _ok(_run([str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
              "--force-reinstall", str(src)], tmp_path, timeout=120))
    shutil.rmtree(src)                     # nothing may still point into the source tree
    out = _ok(_run([str(tmp_path / "venv" / "bin" / "rig"), "run", "--clock", "sim", "--duration", "1", "--no-log",
                    "--quiet"], tmp_path))
    assert "completed" in out and "(the packaged defaults)" in out


# ---- config selection (in-process: fast)

def test_init_copies_the_packaged_configs(tmp_path, capsys) -> None:
    d = tmp_path / "mine"
    assert main(["init", str(d)]) == 0
    for f in ("control.yaml", "rig.yaml", "can.yaml", "sim.yaml"):
        assert (d / f).read_bytes() == (CONFIG_DIR / f).read_bytes()
    exp = load_experiment(d / "table4.yaml")
    assert config_dir(exp, d / "table4.yaml") == d        # the copy's experiment runs the copied configs
    assert load_config(d).config_dir == d
    capsys.readouterr()
    assert main(["init", str(d)]) == 2                     # never overwrites edits silently
    err = capsys.readouterr().err
    assert "already has" in err and "--force" in err and err.count("\n") == 1
    assert main(["init", str(d), "--force"]) == 0


def test_packaged_table4_means_the_packaged_defaults() -> None:
    exp = load_experiment(CONFIG_DIR / "table4.yaml")
    assert exp.config is None and config_dir(exp, CONFIG_DIR / "table4.yaml") is None
    assert load_config(None).config_dir == CONFIG_DIR


def test_a_configs_folder_in_the_cwd_is_not_picked_up(tmp_path, monkeypatch, capsys) -> None:
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "control.yaml").write_text("loop: {period: not-a-number}\n")
    monkeypatch.chdir(tmp_path)
    assert load_config().config_dir == CONFIG_DIR
    assert main(["run", "--clock", "sim", "--duration", "0.5", "--no-log", "--quiet"]) == 0
    assert f"config: {CONFIG_DIR} (the packaged defaults)" in capsys.readouterr().out
    assert main(["run", "--config", "configs", "--clock", "sim", "--duration", "0.5", "--no-log", "--quiet"]) == 2
    err = capsys.readouterr().err          # asked for explicitly, the broken folder is used (and rejected)
    assert err.startswith("rig: config error: configs/") and err.count("\n") == 1


def test_session_metadata_names_the_config_dir(tmp_path, capsys) -> None:
    from rig.session.reader import load_session
    d = tmp_path / "mine"
    assert main(["init", str(d)]) == 0
    out = tmp_path / "s.mcap"
    assert main(["run", "--config", str(d), "--clock", "sim", "--duration", "0.5", "--quiet", "--out", str(out)]) == 0
    assert f"config: {d}\n" in capsys.readouterr().out
    assert load_session(out).meta["config_dir"] == str(d)
