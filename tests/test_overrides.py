"""--set / dotted-path overrides: which file a path lands in, checked like the files, recorded in sessions."""
from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest
import yaml

from rig.cli import main
from rig.config.load import load_config
from rig.config_io.strict_yaml import ConfigError
from rig.config.schema import DEFAULT_CONFIG_DIR
from rig.config.files import CONFIG_FILES, ConfigFiles
from rig.config.overrides import OverrideError, parse_assignment, parse_assignments, resolve_path
from rig.runner import run
from rig.session.reader import load_session

LOCKSTEP = {"loop.clock": "sim", "loop.duration": 1.5, "loop.settle_time": 1.0, "sensing.scheme": "foh"}


def _leaf_paths(data: dict, prefix: str) -> list[str]:
    out = []
    for k, v in data.items():
        p = f"{prefix}.{k}" if prefix else str(k)
        out += _leaf_paths(v, p) if isinstance(v, dict) and v else [p]
    return out


def test_every_field_in_the_files_has_one_unique_path() -> None:
    files = ConfigFiles.read(DEFAULT_CONFIG_DIR)
    prefix = {"control.yaml": "", "rig.yaml": "", "can.yaml": "can", "sim.yaml": "sim"}
    seen: dict[str, str] = {}
    for name in CONFIG_FILES:
        for path in _leaf_paths(files.mappings[name], prefix[name]):
            if path == "sim.plant":            # the empty mapping of sim-only plant overrides
                continue
            target = resolve_path(path, files.mappings)
            assert target.file == name, path
            assert path not in seen, f"{path} in both {seen[path]} and {name}"
            seen[path] = name
    assert {"sensing.filter_cutoff_hz", "plant.J", "sim.faults.seed", "can.encoder_counts_per_rev",
            "can.frames.sync.cob_id"} <= set(seen)
    assert resolve_path("sim.plant.J").file == "sim.yaml"           # the new sim-only plant section
    assert resolve_path("loop.overrun_budget").file == "control.yaml"   # a field the file leaves out


@pytest.mark.parametrize("text, value", [("sensing.filter_cutoff_hz=100", 100), ("plant.J=5e-3", 5e-3),
                                         ("controller.gains=[900, 20.5]", [900, 20.5]), ("loop.cpu=null", None),
                                         ("sensing.scheme=foh+filter", "foh+filter"), ("sim.nonlinear=true", True)])
def test_values_are_yaml_scalars_or_lists(text: str, value: object) -> None:
    assert parse_assignment(text)[1] == value


@pytest.mark.parametrize("items, expect", [
    (["sensing.filter_cutoff_hz"], "expected PATH=VALUE"),
    (["sensing.nope=1"], "unknown field 'nope' of sensing"),
    (["nope.x=1"], "unknown config section 'nope'"),
    (["sim.faults={seed: 1}"], "scalar or a list"),
    (["sim.faults=1"], "is a section"),
    (["loop.period.x=1"], "is a value, not a section"),
])
def test_bad_assignments(items: list[str], expect: str) -> None:
    with pytest.raises(OverrideError, match=expect):
        parse_assignments(items)


@pytest.mark.parametrize("args, expect", [
    (["--set", "sensing.filter_cutoff_hz=-1"], r"override sensing\.filter_cutoff_hz=-1: .+ "
                                               r"\(control\.yaml: sensing\.filter_cutoff_hz\)"),
    (["--set", "sensing.filter_cutoff_hz=fast"], r"expected a number, got 'fast'"),
    (["--set", "sensing.filter_cutoff_hz=600"], r"must be below the Nyquist frequency"),
    (["--set", "sim.plant.J=0"], r"override sim\.plant\.J=0: .+ \(sim\.yaml: plant\.J\)"),
    (["--set", "can.frames.nosuch.cob_id=1"], r"can\.frames has no entry 'nosuch'"),
    (["--set", "sensing.filtr_cutoff_hz=100"], r"--set sensing\.filtr_cutoff_hz: unknown field"),
])
def test_rig_run_set_is_validated_like_the_files(capsys, args: list[str], expect: str) -> None:
    code = main(["run", "--clock", "sim", "--duration", "0.1", "--quiet", "--no-log", *args])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and re.search(expect, err), err


def test_plant_changes_model_and_simulator_sim_plant_only_the_simulator() -> None:
    base = load_config(overrides=LOCKSTEP)
    both = load_config(overrides=LOCKSTEP | {"plant.J": 0.005})
    sim_only = load_config(overrides=LOCKSTEP | {"sim.plant.J": 0.005})
    assert both.plant.J == 0.005 and sim_only.plant.J == base.plant.J == 0.0042
    assert sim_only.sim.plant.J == 0.005 and base.sim.plant.J is None
    r0, r_both, r_sim = (run(c).records for c in (base, both, sim_only))
    # V_d (feed-forward) comes from the rig's model: plant.J moves it, sim.plant.J does not
    assert not np.array_equal(r0["v_d"], r_both["v_d"])
    assert np.array_equal(r0["v_d"], r_sim["v_d"])
    # ... and the simulated physics differ in both cases
    assert not np.array_equal(r0["theta_true"], r_sim["theta_true"])
    assert not np.array_equal(r0["theta_true"], r_both["theta_true"])


def test_set_is_recorded_in_the_session_and_rerun_reproduces_it(tmp_path, capsys) -> None:
    path = tmp_path / "s.mcap"
    sets = ["--set", "sensing.filter_cutoff_hz=100", "--set", "sim.plant.J=0.005", "--set", "loop.settle_time=1"]
    assert main(["run", "--clock", "sim", "--duration", "1.5", "--sensing", "foh+filter", "--quiet",
                 "--out", str(path), *sets]) == 0
    s = load_session(path)
    assert json.loads(s.meta["set"]) == {"sensing.filter_cutoff_hz": 100, "sim.plant.J": 0.005, "loop.settle_time": 1}
    assert s.config["control"]["sensing"]["filter_cutoff_hz"] == 100.0 and s.config["sim"]["plant"]["J"] == 0.005
    # the attached files are the originals; the override is the session's own record
    assert yaml.safe_load(s.attachments["configs/control.yaml"])["sensing"]["filter_cutoff_hz"] == 200.0
    capsys.readouterr()
    assert main(["replay", str(path), "--rerun"]) == 0
    assert "identical" in capsys.readouterr().out


def _declared_leaves(obj: object, prefix: str) -> list[tuple[str, object]]:
    out = []
    for f in dataclasses.fields(obj):
        value, path = getattr(obj, f.name), f"{prefix}.{f.name}" if prefix else f.name
        out += _declared_leaves(value, path) if dataclasses.is_dataclass(value) else [(path, value)]
    return out


def test_every_declared_field_resolves_and_loads_back_with_its_own_value() -> None:
    """The path walker (declared types) and the loader agree: every field the dataclasses declare,
    set in or left out of a file, is a path, and setting all of them to their values changes nothing."""
    cfg = load_config()
    leaves = [*_declared_leaves(cfg.control, ""), *_declared_leaves(cfg.plant, "plant"), *_declared_leaves(cfg.encoder, "encoder"),
              *_declared_leaves(cfg.sim, "sim"), *_declared_leaves(cfg.layout.spec, "can")]
    sections = {p for p, v in leaves if isinstance(v, dict) or p == "sensing.options"}
    assert sections == {"sensing.options", "can.frames"}            # free-form mappings: no leaf of their own
    for path in sections:
        with pytest.raises(OverrideError, match="is a section"):
            resolve_path(path)
    # the model's friction is an identified plant's only (rig.config_io.plant_source): rig.yaml refuses it
    with pytest.raises(ConfigError, match="identified plant only"):
        load_config(overrides={"plant.coulomb": 0.0})
    overrides = {p: list(v) if isinstance(v, tuple) else v for p, v in leaves
                 if p not in sections and p != "plant.coulomb"}
    assert len(overrides) > 60 and {"loop.overrun_budget", "sim.plant.J", "can.nodes.encoder"} <= set(overrides)
    assert all(resolve_path(p).file for p in overrides)
    assert load_config(overrides=overrides).resolved() == cfg.resolved()
