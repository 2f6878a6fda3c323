"""A sensing scheme is one module plus config: a module written here, outside the checkout, and
announced through the ``rig.sensing`` entry-point group, runs ``rig run --clock sim`` end to end,
reruns from its session, and is listed by ``replay --sensing all`` - no rig file edited.

The plugin is "installed" the way pip would leave it, minus pip: a ``*.dist-info`` folder with an
``entry_points.txt`` beside the module, on PYTHONPATH (importlib.metadata finds it there).
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

PLUGIN = '''
"""mean2: the weighted mean of the last two samples, w x[k] + (1 - w) x[k-1] (w = 1: the ZOH)."""
from dataclasses import dataclass

from rig.sensing.base import Scheme


@dataclass(frozen=True)
class Options:
    weight: float = 0.5

    def validate(self):
        if not 0.0 < self.weight <= 1.0:
            raise ValueError("weight: must be in (0, 1]")


class Mean2:
    name = "mean2"

    def __init__(self, weight):
        self.w, self.c = weight, 1.0 - weight
        self.prev = 0.0

    def reset(self, angle, reference=0.0):
        self.prev = angle

    def update(self, angle, reference=0.0):
        out = self.w * angle + self.c * self.prev if self.c else angle
        self.prev = angle
        return out


def build(x):
    return Mean2(x.options.weight)


def loop_stage(period, cfg, options):
    """S(z) = w + (1 - w) z^-1: the start-up stability check models this scheme too."""
    return [options.weight, 1.0 - options.weight], [1.0, 0.0]


SCHEMES = (Scheme("mean2", build, fields=("velocity_cutoff_hz", "velocity_source"), options=Options,
                  loop_stage=loop_stage,
                  summary="weighted mean of the last two samples"),)
'''


def _install(tmp_path: Path) -> dict[str, str]:
    site = tmp_path / "site"
    (site / "rig_mean2-0.1.dist-info").mkdir(parents=True)
    (site / "rig_mean2.py").write_text(textwrap.dedent(PLUGIN))
    (site / "rig_mean2-0.1.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: rig-mean2\nVersion: 0.1\n")
    (site / "rig_mean2-0.1.dist-info" / "entry_points.txt").write_text("[rig.sensing]\nmean2 = rig_mean2\n")
    env = dict(os.environ, PYTHONPATH=str(site))
    return env


def _rig(env: dict[str, str], cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], env=env, cwd=cwd, text=True,
                          capture_output=True, timeout=600)


def _pp(out: str) -> list[str]:
    return re.findall(r"peak-to-peak [0-9.]+ %", out)


def test_a_scheme_from_another_package_runs_end_to_end(tmp_path: Path) -> None:
    env = _install(tmp_path)
    cfg = tmp_path / "cfg"
    assert _rig(env, tmp_path, "init", str(cfg)).returncode == 0
    run = ("run", "--clock", "sim", "--duration", "3", "--config", str(cfg))

    helped = _rig(env, tmp_path, "run", "--help")
    assert "mean2" in helped.stdout                                # --sensing choices ask the registry

    # weight 1 is the ZOH to the last bit: the plugin's own code and its options really ran
    control = cfg / "control.yaml"
    text = control.read_text()
    control.write_text(text.replace("  options:\n", "  options:\n    mean2: {weight: 1.0}\n", 1))
    one = _rig(env, tmp_path, *run, "--sensing", "mean2", "--out", str(tmp_path / "one.mcap"))
    assert one.returncode == 0, one.stderr
    assert "sensing mean2" in one.stdout and "completed" in one.stdout
    zoh = _rig(env, tmp_path, *run, "--sensing", "zoh", "--no-log")
    assert zoh.returncode == 0, zoh.stderr
    assert _pp(one.stdout) == _pp(zoh.stdout) and len(_pp(zoh.stdout)) == 2

    control.write_text(text.replace("  options:\n", "  options:\n    mean2: {weight: 0.5}\n", 1))
    half = _rig(env, tmp_path, *run, "--sensing", "mean2", "--no-log")
    assert half.returncode == 0, half.stderr
    assert _pp(half.stdout) != _pp(zoh.stdout)

    rerun = _rig(env, tmp_path, "replay", str(tmp_path / "one.mcap"), "--rerun")
    assert rerun.returncode == 0 and "identical" in rerun.stdout, rerun.stdout + rerun.stderr
    offline = _rig(env, tmp_path, "replay", str(tmp_path / "one.mcap"), "--sensing", "all")
    assert offline.returncode == 0, offline.stderr
    assert "mean2" in offline.stdout and "kalman" in offline.stdout

    # its options are checked like any config field: one line naming the file and field, exit 2
    control.write_text(text.replace("  options:\n", "  options:\n    mean2: {weight: 2.0}\n", 1))
    bad = _rig(env, tmp_path, *run, "--sensing", "mean2", "--no-log")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "control.yaml" in bad.stderr and "sensing.options" in bad.stderr and "weight" in bad.stderr


def test_without_the_plugin_the_scheme_is_refused_by_name(tmp_path: Path) -> None:
    out = _rig(dict(os.environ), tmp_path, "run", "--clock", "sim", "--sensing", "mean2")
    assert out.returncode == 2 and "mean2" in out.stderr and "zoh" in out.stderr
