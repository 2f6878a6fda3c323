"""One source for the model's plant (issue 25 item 3): rig.yaml ``plant: {from: plant.yaml}``.

The truth each test checks against is computed here from plant.yaml's numbers (a1, a2, b0, c),
never through rig's PendulumParams properties alone: the gains against scipy's own discrete LQR on
the exact ZOH matrices built here with a matrix exponential, the feed-forward against eq. 9 with
the friction term written out, the motor constants against what the file and rig.yaml say.
"""
from __future__ import annotations

import hashlib
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import yaml

from rig.cli import main
from rig.config.load import load_config
from rig.configs import CONFIG_DIR
from rig.config_io.strict_yaml import ConfigError
from rig.plant import PendulumParams

IDENT = {"a1": 40.0, "a2": 1.2, "b0": 3.5, "coulomb": 0.8}


def _config(tmp_path: Path, plant: dict, ident: dict | None = None, mode: str = "voltage",
            derived: dict | None = None, extra: dict | None = None, hardware: str = "rig_nodes") -> Path:
    """A copy of the packaged configs whose rig.yaml's plant section is ``plant``, with a
    plant.yaml beside it (``ident``, ``mode``, ``derived``, ``extra`` keys)."""
    d = tmp_path / "cfg"
    shutil.copytree(CONFIG_DIR, d, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    (d / "rig.yaml").write_text(yaml.safe_dump({"hardware": hardware, "plant": plant}))
    doc = {"identified": dict(IDENT if ident is None else ident), "mode": mode, **(extra or {})}
    if derived is not None:
        doc["derived"] = derived
    (d / "plant.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return d


def _zoh(a1: float, a2: float, b0: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH of x' = [[0, 1], [−a1, −a2]] x + [0, b0] u: expm of the augmented matrix."""
    M = np.zeros((3, 3))
    M[0, 1], M[1, 0], M[1, 1], M[1, 2] = 1.0, -a1, -a2, b0
    E = scipy.linalg.expm(M * T)
    return E[:2, :2], E[:2, 2:3]


def _lqr(a1: float, a2: float, b0: float, T: float, q: tuple[float, float], r: float) -> np.ndarray:
    Phi, Gam = _zoh(a1, a2, b0, T)
    Q, R = np.diag(q), np.array([[r]])
    P = scipy.linalg.solve_discrete_are(Phi, Gam, Q, R)
    return np.linalg.solve(R + Gam.T @ P @ Gam, Gam.T @ P @ Phi)[0]


def test_table1_path_is_unchanged() -> None:
    cfg = load_config()
    assert cfg.plant == PendulumParams() and cfg.plant_source is None
    assert "plant_source" not in cfg.resolved()
    assert not any("coulomb" in d for d in cfg.defaults)


@pytest.mark.parametrize("given", [{}, {"Ra": 2.9, "Ki": 0.071}, {"Ra": 2.9, "Ki": 0.071, "Kb": 0.05, "l": 0.4}])
def test_identified_plant_has_exactly_its_combinations(tmp_path, given) -> None:
    d = _config(tmp_path, {"from": "plant.yaml", **given})
    cfg = load_config(d)
    p, a = cfg.plant, IDENT
    assert math.isclose(p.stiffness, a["a1"], rel_tol=1e-12)
    assert math.isclose(p.damping, a["a2"], rel_tol=1e-12)
    assert math.isclose(p.gain, a["b0"], rel_tol=1e-12)
    assert math.isclose(p.friction, a["coulomb"], rel_tol=1e-12)
    # the given values are rig.yaml's, else Table 1's (listed as defaults); Kb = Ki unless given
    t1 = PendulumParams()
    ra, ki = given.get("Ra", t1.Ra), given.get("Ki", t1.Ki)
    assert (p.Ra, p.Ki, p.Kb) == (ra, ki, given.get("Kb", ki))
    assert math.isclose(p.J, ki / (ra * a["b0"]), rel_tol=1e-12)
    assert ("rig.yaml: plant.Ra" in cfg.defaults) == ("Ra" not in given)
    src = cfg.plant_source
    assert src.sha256 == hashlib.sha256((d / "plant.yaml").read_bytes()).hexdigest()
    assert src.identified == a and src.mode == "voltage"


def test_derived_set_gives_ra_and_ki_and_a_conflicting_rig_yaml_is_refused(tmp_path) -> None:
    derived = {"J": 0.005, "b": 0.004, "ml": 0.04, "Ki": 0.06, "Kb": 0.06, "Ra": 0.06 / (3.5 * 0.005),
               "friction_torque": 0.004, "note": "derived"}
    cfg = load_config(_config(tmp_path, {"from": "plant.yaml"}, derived=derived))
    assert (cfg.plant.Ki, cfg.plant.Ra) == (0.06, derived["Ra"])
    assert math.isclose(cfg.plant.J, 0.005, rel_tol=1e-12)
    with pytest.raises(ConfigError, match=r"rig\.yaml: plant\.Ra: 3\.4, but plant\.yaml's derived set"):
        load_config(_config(tmp_path / "b", {"from": "plant.yaml", "Ra": 3.4}, derived=derived))


def test_set_plant_from_replaces_the_table1_fields_and_keeps_the_given_ones(tmp_path) -> None:
    d = _config(tmp_path, {**{k: v for k, v in vars(PendulumParams()).items() if k != "coulomb"}})
    cfg = load_config(d, overrides={"plant.from": "plant.yaml"})
    assert math.isclose(cfg.plant.gain, IDENT["b0"], rel_tol=1e-12)
    assert cfg.plant.Ra == 3.4 and cfg.plant_source is not None


BAD = [
    ({"from": "missing.yaml"}, None, "voltage", "rig_nodes", r"missing\.yaml: cannot read"),
    ({"from": "plant.yaml"}, {**IDENT, "a3": 1.0}, "voltage", "rig_nodes", r"plant\.yaml: identified\.a3: unknown key"),
    ({"from": "plant.yaml"}, {k: v for k, v in IDENT.items() if k != "b0"}, "voltage", "rig_nodes",
     r"plant\.yaml: identified\.b0: missing required key"),
    ({"from": "plant.yaml"}, {**IDENT, "b0": -3.0}, "voltage", "rig_nodes", r"plant\.yaml: identified\.b0: must be > 0"),
    ({"from": "plant.yaml"}, {**IDENT, "a2": 0.01}, "voltage", "rig_nodes",
     r"plant\.yaml: identified\.a2: 0\.01 1/s is below the back-emf damping"),
    ({"from": "plant.yaml"}, {**IDENT, "b0": 1e-4}, "voltage", "rig_nodes", r"plant\.yaml: identified\.b0: gives J = "),
    ({"from": "plant.yaml"}, None, "torque", "rig_nodes",
     r"plant\.yaml: mode: 'torque', but the profile's operation mode is 'voltage'"),
    ({"from": "plant.yaml"}, None, "speed", "rig_nodes", r"plant\.yaml: mode: expected .voltage. or .torque., got .speed."),
    ({"from": "plant.yaml", "J": 0.004}, None, "voltage", "rig_nodes", r"rig\.yaml: plant\.J: set by plant\.yaml"),
    ({"from": 3}, None, "voltage", "rig_nodes", r"rig\.yaml: plant\.from: expected the path"),
    ({"m": 0.125, "coulomb": 0.01}, None, "voltage", "rig_nodes", r"rig\.yaml: plant\.coulomb: the model's friction"),
    ({"from": "plant.yaml"}, None, "torque", "cia402", r"plant\.yaml: mode: 'torque', but the profile's operation "
                                                       r"mode is 'voltage'"),
]


@pytest.mark.parametrize("plant,ident,mode,hardware,line", BAD)
def test_a_bad_plant_source_is_one_line_naming_file_and_field(tmp_path, capsys, plant, ident, mode, hardware,
                                                              line) -> None:
    d = _config(tmp_path, plant, ident, mode, hardware=hardware)
    assert main(["gains", "--config", str(d)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert re.search(line, err), err


def test_cia402_torque_mode_reads_the_resolved_plant(tmp_path) -> None:
    """cia402's torque conversion (load_motor, the profile's motor constants) goes through the
    same resolution as the model: a torque-mode plant.yaml (b0 = 1/J), rig.yaml's Ra/Ki; and a
    --set plant.Ki reaches the profile too."""
    from rig.drivers.profiles.cia402.config import load_cia402
    d = _config(tmp_path, {"from": "plant.yaml", "Ra": 2.5, "Ki": 0.05}, {**IDENT, "b0": 250.0}, "torque",
                hardware="cia402")
    text = (d / "cia402.yaml").read_text()
    (d / "cia402.yaml").write_text(text.replace("operation: voltage", "operation: torque"))
    assert "operation: torque" in (d / "cia402.yaml").read_text()
    motor = load_cia402(d / "cia402.yaml").motor
    assert (motor.Ki, motor.Kb, motor.Ra) == (0.05, 0.05, 2.5)
    cfg = load_config(d, overrides={"plant.Ki": 0.06})
    assert math.isclose(cfg.plant.J, 1.0 / 250.0, rel_tol=1e-12)
    # the V-equivalent model: the command→angle map the identification saw, a2 included
    assert math.isclose(cfg.plant.damping, IDENT["a2"], rel_tol=1e-12)
    assert math.isclose(cfg.plant.gain, 250.0 * 0.06 / 2.5, rel_tol=1e-12)
    m = cfg.hardware_config.motor
    assert (m.Ki, m.Kb, m.Ra) == (0.06, 0.06, 2.5)


def test_torque_mode_takes_the_recorded_conversion_out_of_a2(tmp_path) -> None:
    """The identification's profile converted with Ki = Kb = 0.05, Ra = 2.5 (plant.yaml
    ``conversion``); the bench now converts with Ki = Kb = 0.06: the bearing's b is a2·J minus the
    back-EMF the profile took out then, the model's damping adds today's."""
    d = _config(tmp_path, {"from": "plant.yaml", "Ra": 2.5, "Ki": 0.06}, {**IDENT, "b0": 250.0}, "torque",
                extra={"conversion": {"Ki": 0.05, "Kb": 0.05, "Ra": 2.5}}, hardware="cia402")
    text = (d / "cia402.yaml").read_text()
    (d / "cia402.yaml").write_text(text.replace("operation: voltage", "operation: torque"))
    cfg = load_config(d)
    J = 1.0 / 250.0
    b = IDENT["a2"] * J - 0.05 * 0.05 / 2.5
    assert math.isclose(cfg.plant.b, b, rel_tol=1e-12)
    assert math.isclose(cfg.plant.damping, (b + 0.06 * 0.06 / 2.5) / J, rel_tol=1e-12)
    assert math.isclose(cfg.plant.gain, 0.06 / (2.5 * J), rel_tol=1e-12)


def _law(cfg):
    from rig.control.law import ControlLaw
    return ControlLaw(cfg)


@pytest.mark.parametrize("on", [False, True])
def test_friction_feedforward_is_eq9_plus_c_sign_over_b0(tmp_path, on) -> None:
    d = _config(tmp_path, {"from": "plant.yaml"})
    cfg = load_config(d, overrides={"controller.friction_feedforward": on, "controller.feedforward_at": "sample"})
    law = _law(cfg)
    a, T = IDENT, cfg.control.loop.period
    tr = cfg.control.trajectory
    w = 2.0 * math.pi * tr.frequency
    for k in (0, 1, 60, 125, 126, 250, 300, 380, 999):     # θ̇_d > 0, = 0 (k=125: cos = 0 is not exact), < 0
        law.reference(k)
        law.update(k, 0.0)
        t = k * T
        th, thd, thdd = tr.amplitude * math.sin(w * t), tr.amplitude * w * math.cos(w * t), \
            -tr.amplitude * w * w * math.sin(w * t)
        want = (thdd + a["a2"] * thd + a["a1"] * th) / a["b0"]
        if on:
            want += math.copysign(a["coulomb"] / a["b0"], thd) if thd != 0.0 else 0.0
        assert math.isclose(law.v_d, want, rel_tol=1e-9, abs_tol=1e-12), (k, law.v_d, want)


def test_friction_feedforward_without_a_friction_model_is_refused(tmp_path, capsys) -> None:
    assert main(["run", "--clock", "sim", "--no-log", "--set", "controller.friction_feedforward=true"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "friction_feedforward" in err, err
    d = _config(tmp_path, {"m": 0.125})
    text = (d / "control.yaml").read_text()
    (d / "control.yaml").write_text(text.replace("friction_feedforward: false", "friction_feedforward: true"))
    with pytest.raises(ConfigError, match=r"control\.yaml: controller\.friction_feedforward: true, but the model "
                                          r"has no Coulomb friction"):
        load_config(d)


def test_the_stability_check_reads_the_identified_plant(tmp_path, capsys) -> None:
    """Table 1's gains on a plant with 300× its b0 put a pole outside the unit circle (b0·K2 T ≫ 2):
    `rig run` refuses it, where on Table 1 it runs."""
    d = _config(tmp_path, {"from": "plant.yaml", "Ki": 0.001, "Ra": 0.01}, {**IDENT, "b0": 1000.0})
    Phi, Gam = _zoh(IDENT["a1"], IDENT["a2"], 1000.0, 1e-3)
    k = np.array([load_config(d).control.controller.gains])
    assert max(abs(np.linalg.eigvals(Phi - Gam @ k))) > 1.0        # the truth: unstable with these gains
    assert main(["run", "--config", str(d), "--clock", "sim", "--duration", "0.5", "--no-log", "--quiet"]) == 2
    assert "stab" in capsys.readouterr().err.lower()


def test_kalman_designs_on_the_identified_plant(tmp_path) -> None:
    d = _config(tmp_path, {"from": "plant.yaml"})
    cfg = load_config(d, overrides={"sensing.scheme": "kalman"})
    law = _law(cfg)
    Phi, Gam = _zoh(IDENT["a1"], IDENT["a2"], IDENT["b0"], cfg.control.loop.period)
    assert np.allclose(law.sensing.phi[:2, :2], Phi, rtol=1e-9, atol=1e-12)
    assert np.allclose(law.sensing.gam[:2], Gam[:, 0], rtol=1e-9, atol=1e-15)


def test_gains_and_run_use_an_identified_plant(tmp_path, capsys, monkeypatch) -> None:
    """Issue 25: identify a plant unlike the model (J 0.005), point a copied config at its
    plant.yaml: `rig gains` prints the LQR of the identified coefficients, `rig run`'s session
    records the plant it used, the report says it, and the session reruns identically."""
    monkeypatch.chdir(tmp_path)
    assert main(["identify", "--clock", "sim", "--set", "sim.plant.J=0.005", "--duration", "6", "--boot", "2",
                 "--quiet", "--out", "id"]) == 0
    capsys.readouterr()
    doc = yaml.safe_load((tmp_path / "id" / "plant.yaml").read_text())
    a = doc["identified"]
    assert main(["init", "cfg"]) == 0
    (tmp_path / "cfg" / "rig.yaml").write_text("hardware: rig_nodes\nplant:\n  from: ../id/plant.yaml\n")
    capsys.readouterr()
    assert main(["gains", "--config", "cfg"]) == 0
    out = capsys.readouterr().out
    cfg = load_config(tmp_path / "cfg", gains_required=False)
    cc = cfg.control.controller
    want = _lqr(a["a1"], a["a2"], a["b0"], cfg.control.loop.period,
                (1.0 / cc.max_angle_error ** 2, 1.0 / cc.max_velocity_error ** 2), 1.0 / cc.max_feedback_voltage ** 2)
    assert f"K = [{want[0]:.2f}, {want[1]:.3f}]" in out, out
    assert f"{tmp_path / 'id' / 'plant.yaml'}" in out
    # the identified plant is not Table 1's: these gains differ from rig.yaml's default design
    t1 = _lqr(PendulumParams().stiffness, PendulumParams().damping, PendulumParams().gain, cfg.control.loop.period,
              (1.0 / cc.max_angle_error ** 2, 1.0 / cc.max_velocity_error ** 2), 1.0 / cc.max_feedback_voltage ** 2)
    assert abs(want[1] - t1[1]) > 0.5
    from rig.control.model import lqr_gains
    got = lqr_gains(cfg.plant, cfg.control.loop.period, 1.0 / cc.max_angle_error ** 2,
                    1.0 / cc.max_velocity_error ** 2, 1.0 / cc.max_feedback_voltage ** 2)
    assert np.allclose(got, want, rtol=1e-8)

    session = tmp_path / "s.mcap"
    assert main(["run", "--config", "cfg", "--clock", "sim", "--duration", "1", "--quiet", "--out", str(session)]) == 0
    out = capsys.readouterr().out
    assert "model plant: identified, from" in out
    from rig.session.conditions import conditions
    from rig.session.reader import load_session
    s = load_session(session)
    src = s.config["plant_source"]
    assert src["sha256"] == hashlib.sha256((tmp_path / "id" / "plant.yaml").read_bytes()).hexdigest()
    assert src["identified"] == a and src["path"] == str((tmp_path / "id" / "plant.yaml").resolve())
    assert src["text"] == (tmp_path / "id" / "plant.yaml").read_text()
    assert math.isclose(s.config["plant"]["J"], s.config["plant"]["Ki"] / (s.config["plant"]["Ra"] * a["b0"]))
    line = conditions(s)
    assert "model plant identified, from" in line and src["sha256"][:12] in line
    # cia402 (whose config loading reads rig.yaml too) on the same plant
    session2 = tmp_path / "s2.mcap"
    assert main(["run", "--config", "cfg", "--hardware", "cia402", "--clock", "sim", "--duration", "0.5",
                 "--quiet", "--out", str(session2)]) == 0
    capsys.readouterr()
    # the rerun reads the recorded copy, so it needs neither the file nor its path
    (tmp_path / "id" / "plant.yaml").rename(tmp_path / "id" / "moved.yaml")
    for path in (session, session2):
        assert main(["replay", str(path), "--rerun"]) == 0
        assert "identical" in capsys.readouterr().out


def test_a_session_on_a_plant_with_a_derived_set_reruns_after_the_file_moved(tmp_path, capsys) -> None:
    """Ra and Ki from plant.yaml's derived set: the session records where they came from without
    the file's path, so the rerun (which reads the recorded copy elsewhere) reproduces its config."""
    derived = {"J": 0.005, "b": 0.004, "ml": 0.04, "Ki": 0.06, "Kb": 0.06, "Ra": 0.06 / (3.5 * 0.005),
               "friction_torque": 0.004, "note": "derived"}
    d = _config(tmp_path / "a", {"from": "plant.yaml"}, derived=derived)
    session = tmp_path / "s.mcap"
    assert main(["run", "--config", str(d), "--clock", "sim", "--duration", "0.3", "--quiet", "--out",
                 str(session)]) == 0
    capsys.readouterr()
    (d / "plant.yaml").rename(d / "moved.yaml")
    assert main(["replay", str(session), "--rerun"]) == 0
    assert "identical" in capsys.readouterr().out


def test_torque_mode_identification_gives_back_the_simulated_bench(tmp_path, capsys, monkeypatch) -> None:
    """cia402 in torque mode on the embedded device (whose torque drive has no back-EMF: the
    profile's V-equivalent takes Kb·ω̂ out, so the bench seen from the command is Table 1): the
    identified plant.yaml records the conversion, its derived b is the bearing's, and the model
    resolved from it is Table 1's within the identification's tolerances."""
    monkeypatch.chdir(tmp_path)
    assert main(["init", "cfg"]) == 0
    text = (tmp_path / "cfg" / "cia402.yaml").read_text()
    (tmp_path / "cfg" / "cia402.yaml").write_text(text.replace("operation: voltage", "operation: torque"))
    assert main(["identify", "--config", "cfg", "--hardware", "cia402", "--clock", "sim", "--duration", "6",
                 "--boot", "2", "--quiet", "--out", "id"]) == 0
    capsys.readouterr()
    doc = yaml.safe_load((tmp_path / "id" / "plant.yaml").read_text())
    t1 = PendulumParams()
    assert doc["mode"] == "torque" and doc["conversion"] == {"Ki": t1.Ki, "Kb": t1.Kb, "Ra": t1.Ra}
    assert doc["derived"]["b"] == pytest.approx(t1.b, rel=0.03)
    (tmp_path / "cfg" / "rig.yaml").write_text("hardware: cia402\nplant:\n  from: ../id/plant.yaml\n")
    p = load_config(tmp_path / "cfg").plant
    assert p.J == pytest.approx(t1.J, rel=0.01) and p.b == pytest.approx(t1.b, rel=0.03)
    assert p.gain == pytest.approx(t1.gain, rel=0.01) and p.damping == pytest.approx(t1.damping, rel=0.03)
