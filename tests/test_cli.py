"""The command line: a lockstep run end to end, and bad config as a one-line error, exit 2."""
from __future__ import annotations

import re

import pytest

from rig.cli import main
from tests.helpers import config_dir_copy


def test_rig_run_lockstep_prints_summary(capsys, tmp_path) -> None:
    out_file = tmp_path / "s.mcap"
    code = main(["run", "--clock", "sim", "--duration", "3", "--sensing", "zoh", "--quiet", "--out", str(out_file)])
    out = capsys.readouterr().out
    assert code == 0
    assert "sensing zoh, clock sim, 3000 ticks" in out and "completed" in out
    assert f"session: {out_file}" in out and out_file.stat().st_size > 0
    m = re.search(r"tracking error vs encoder θ: peak-to-peak ([0-9.]+) %", out)
    assert m and 0.5 < float(m.group(1)) < 20


@pytest.mark.parametrize("edit, expect", [
    ({"control": {"loop": {"perod": 0.001}}}, r"control\.yaml: loop\.perod: unknown key"),
    ({"control": {"loop": {"period": "fast"}}}, r"control\.yaml: loop\.period: expected a number"),
    ({"control": {"controller": {"gains": [1.0]}}}, r"control\.yaml: controller\.gains: too few items \(item 1 missing\)"),
    ({"control": {"safety": {"voltage_limit": -1}}}, r"control\.yaml: safety\.voltage_limit: must be > 0, got -1"),
    ({"control": {"sensing": {"scheme": "cubic"}}}, r"control\.yaml: sensing\.scheme: unknown sensing scheme"),
    ({"rig": {"plant": {"J": 0}}}, r"rig\.yaml: plant\.J: must be > 1e-08, got 0"),
    ({"sim": {"quantiser": "ceil"}}, r"sim\.yaml: quantiser: expected 'floor' or 'round', got 'ceil'"),
])
def test_bad_config_is_one_line_exit_2(tmp_path, capsys, edit, expect) -> None:
    d = config_dir_copy(tmp_path, **edit)
    code = main(["run", "--config", str(d), "--clock", "sim", "--duration", "0.1", "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and re.search(expect, err), err


def test_yaml_syntax_error_names_file_and_line(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path)
    (d / "sim.yaml").write_text("nonlinear: [\n")
    assert main(["gains", "--config", str(d)]) == 2
    err = capsys.readouterr().err
    assert "sim.yaml: line" in err and "invalid YAML" in err and err.count("\n") == 1


def test_yaml_cannot_run_code(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path)
    (d / "sim.yaml").write_text("nonlinear: !!python/object/apply:os.system ['echo pwned']\n")
    assert main(["gains", "--config", str(d)]) == 2
    assert "invalid YAML" in capsys.readouterr().err


def test_bad_duration_on_command_line(capsys) -> None:
    assert main(["run", "--clock", "sim", "--duration", "-1", "--quiet"]) == 2
    assert "loop.duration: must be > 0" in capsys.readouterr().err


def test_gains_command_prints_lqr(capsys) -> None:
    assert main(["gains"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"K = \[\d+\.\d+, \d+\.\d+\]", out)


def test_status_line_states_the_error_base() -> None:
    """The live line's error: mrad, and the percent with its base (2A = 0.2 rad) spelled out."""
    import io
    from types import SimpleNamespace

    import numpy as np

    from rig.commands.run import StatusLine
    from rig.config.load import load_config
    cfg = load_config()
    loop = SimpleNamespace(k=500, period=0.001, n_ticks=10000, scheme="foh", last_error=0.0005,
                           records=SimpleNamespace(columns={"lateness": np.zeros(1000)}),
                           counters=SimpleNamespace(missed_deadlines=0, missed_samples=0))
    line = StatusLine(loop, cfg, stream=io.StringIO()).line()
    assert "e  +0.500 mrad ( +0.25 % of 2A = 0.2 rad)" in line, line


def test_an_unknown_option_shows_the_sub_commands_usage(capsys) -> None:
    with pytest.raises(SystemExit) as info:
        main(["run", "--sensor", "foh"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: rig run ") and err.rstrip().endswith("rig run: error: unrecognized arguments: "
                                                                        "--sensor foh")


def test_every_folder_output_takes_dash_o() -> None:
    from rig.cli import parse
    for argv, want in ((["sweep", "s.yaml", "-o", "d"], "d"), (["study", "-o", "d"], "d"),
                       (["report", "s.mcap", "-o", "d"], "d"), (["experiment", "table4", "-o", "d"], "d")):
        assert str(parse(argv).out) == want, argv
