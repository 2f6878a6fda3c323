"""Configs declared, not hand-validated (issue 22): moved options under both names, replace() as a
load, plugin options as plain dataclasses with declared constraints."""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import pytest
from pydantic import Field

from rig.config.load import load_config
from rig.config.schema import DEFAULT_CONFIG_DIR
from rig.config_io.strict_yaml import ConfigError, load_dataclass


def _dir(tmp_path: Path, sensing_lines: str) -> Path:
    d = tmp_path / "c"
    shutil.copytree(DEFAULT_CONFIG_DIR, d, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    text = (d / "control.yaml").read_text()
    start = text.index("  options:\n")
    end = text.index("  # 2nd-order low-pass")
    (d / "control.yaml").write_text(text[:start] + sensing_lines + text[end:])
    return d


OLD = "  edge_window: 7.0\n  kalman_input_noise_v: 0.2\n  kalman_disturbance_rate_v: 3.0\n"
NEW = "  options: {edge: {window: 7.0}, kalman: {input_noise_v: 0.2, disturbance_rate_v: 3.0}}\n"


def test_moved_options_load_alike_under_old_and_new_names(tmp_path):
    old, new = load_config(_dir(tmp_path / "o", OLD)), load_config(_dir(tmp_path / "n", NEW))
    assert old.resolved() == new.resolved()                 # what a session embeds: one form
    s = new.control.sensing
    assert (s.edge_window, s.kalman_input_noise_v, s.kalman_disturbance_rate_v) == (7.0, 0.2, 3.0)
    kal = new.replace(sensing={"scheme": "kalman"}).control.sensing.scheme_options()
    assert (kal.input_noise_v, kal.disturbance_rate_v) == (0.2, 3.0)
    assert new.replace(sensing={"scheme": "edge"}).control.sensing.scheme_options().window == 7.0


def test_both_names_disagreeing_is_one_line_naming_the_field(tmp_path):
    d = _dir(tmp_path, "  edge_window: 5.0\n  options: {edge: {window: 7.0}}\n")
    with pytest.raises(ConfigError, match=r"control\.yaml: sensing\.options\.edge\.window: 7\.0, but its old "
                                          r"name sensing\.edge_window says 5\.0"):
        load_config(d)


def test_overrides_reach_a_moved_option_by_either_path():
    for path in ("sensing.options.kalman.input_noise_v", "sensing.kalman_input_noise_v"):
        assert load_config(overrides={path: 0.4}).control.sensing.kalman_input_noise_v == 0.4
    with pytest.raises(ConfigError, match=r"override sensing\.options\.edge\.window=-1\.0: must be >= 0"):
        load_config(overrides={"sensing.options.edge.window": -1.0})


def test_replace_is_checked_like_a_load_sim_file_included():
    cfg = load_config()
    with pytest.raises(ValueError, match=r"quantiser: 'floor' disagrees with control\.yaml sensing\.encoder_quantiser"):
        cfg.replace(sensing={"encoder_quantiser": "round"})      # sim.yaml says floor: the old replace let it by
    with pytest.raises(ValueError, match=r"^loop\.duration: must be a finite number"):
        cfg.replace(loop={"duration": float("inf")})
    short = cfg.replace(loop={"duration": 0.5})                   # settle_time 2 s: a file rule, not a run's
    assert short.control.loop.duration == 0.5 and short.defaults == cfg.defaults


@dataclass(frozen=True)
class _PluginOptions:
    weight: Annotated[float, Field(gt=0.0, le=1.0)] = 0.5
    taps: int = 2


def test_a_plain_dataclass_with_declared_constraints_loads_strictly():
    assert load_dataclass(_PluginOptions, {"weight": 1}, "f.yaml", "options.p").weight == 1.0
    for data, problem in (({"weight": 1.5}, "options.p.weight: must be <= 1"),
                          ({"taps": True}, "options.p.taps: expected an integer, got True"),
                          ({"taps": "2"}, "options.p.taps: expected an integer, got '2'"),
                          ({"weight": float("nan")}, "options.p.weight: must be a finite number"),
                          ({"wieght": 0.5}, "options.p.wieght: unknown key")):
        with pytest.raises(ConfigError, match="^f\\.yaml: " + problem.replace(".", "\\.")):
            load_dataclass(_PluginOptions, data, "f.yaml", "options.p")
