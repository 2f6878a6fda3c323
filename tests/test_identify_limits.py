"""``rig identify``'s excitation keeps to its configured limits (issue 25: "The excitation never
leaves its configured voltage and angle limits, shown by a test over random plants and
settings"), and control.yaml's identify section is checked at load.

The check is independent of the command's limiter: it reads the logged session's MCAP columns
(the commanded voltage, the encoder's and the simulator's true angle) and compares them with the
limits the test itself configured. A drawn setting may leave no usable excitation (a voltage
limit that friction holds still, a window below the counts asked for): the command must then
refuse in one line, without a session to fit."""
from __future__ import annotations

import math
import random
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings, strategies as st

from rig.configs import CONFIG_DIR
from rig.plant import PendulumParams

SAFETY_ANGLE_LIMIT = 0.5        # rad: configs/control.yaml safety.angle_limit, which the test keeps
TRAJECTORY = (0.1, 2.0)         # rad, Hz: configs/control.yaml's eq. 7 reference (for the friction range)


def _plant(seed: int) -> tuple[PendulumParams, float]:
    """A plant within ±30 % of Table 1 and its Coulomb friction torque (N·m): c = torque/J drawn
    in [0, 0.2·b0·max|V_d|], V_d eq. 9's feed-forward of Table 1 on the reference (issue 25)."""
    rng = random.Random(seed)
    base = PendulumParams()
    params = PendulumParams(**{k: getattr(base, k) * rng.uniform(0.7, 1.3)
                               for k in ("m", "l", "J", "Ra", "Kb", "Ki", "b")})
    amp, freq = TRAJECTORY
    w = 2.0 * math.pi * freq
    v_d_max = amp * abs(complex(base.stiffness - w * w, base.damping * w)) / base.gain
    c = rng.uniform(0.0, 0.2 * base.gain * v_d_max)
    return params, c * params.J


def _one_error(err: list[str]) -> bool:
    """One error line, no traceback (each loop run also says it is starting: `rig run: ...`)."""
    return [ln for ln in err if not ln.startswith("rig run: ")] == [ln for ln in err if ln.startswith("rig: error: ")] \
        and sum(ln.startswith("rig: error: ") for ln in err) == 1


def _run(tmp, capsys, plant_seed: int, band: tuple[float, float], vlim: float, margin: float,
         start: float) -> tuple[int, list[str], dict | None]:
    """One short lockstep ``rig identify``: (exit code, stderr lines, the session's columns)."""
    from rig.cli import main
    from rig.session.reader import load_session
    import yaml

    params, torque = _plant(plant_seed)
    sets = [f"sim.plant.{k}={getattr(params, k)!r}" for k in ("m", "l", "J", "Ra", "Kb", "Ki", "b")]
    sets += [f"sim.plant.coulomb={torque!r}", f"identify.voltage_limit={vlim!r}",
             f"identify.angle_margin={margin!r}", f"identify.start_amplitude={start!r}"]
    out = tmp / "id"
    capsys.readouterr()
    code = main(["identify", "--clock", "sim", "--duration", "3", "--boot", "1", "--quiet",
                 "--band", repr(band[0]), repr(band[1]), "--out", str(out)]
                + [a for s in sets for a in ("--set", s)])
    err = capsys.readouterr().err.strip().splitlines()
    if code != 0:
        return code, err, None
    doc = yaml.safe_load((out / "plant.yaml").read_text())
    s = load_session(doc["excitation"]["session"])
    cols = {k: np.asarray(s.ticks[k], float) for k in ("v_a", "theta_raw", "theta_true")}
    # plant.yaml and the session record the settings used
    run = doc["excitation"]
    assert (run["band_hz"], run["voltage_limit_v"], run["angle_margin"]) == ([band[0], band[1]], vlim, margin)
    assert s.config["control"]["identify"]["voltage_limit"] == vlim
    assert list(s.config["control"]["identify"]["band_hz"]) == [band[0], band[1]]
    return code, err, cols


def test_the_excitation_stays_inside_its_configured_limits(tmp_path, capsys, monkeypatch) -> None:
    """Random plants (Table 1 ± 30 %, friction in issue 25's range) and random settings (band,
    voltage limit, angle margin, start amplitude): every tick of the logged excitation commands
    at most the voltage limit and its angle, encoder and true, stays within angle_margin ×
    safety.angle_limit; or the command refuses in one line."""
    monkeypatch.chdir(tmp_path)
    outcomes: list[str] = []
    counter = iter(range(1000))

    # derandomized: the same examples every run; no shrinking (each example is a few runs of the loop)
    @settings(max_examples=12, deadline=None, derandomize=True, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(plant_seed=st.integers(0, 10_000),
           lo=st.floats(0.1, 0.8), hi=st.floats(1.5, 4.0),
           vlim=st.floats(0.3, 10.0), margin=st.floats(0.15, 0.9), start=st.floats(0.05, 1.0))
    def example(plant_seed: int, lo: float, hi: float, vlim: float, margin: float, start: float) -> None:
        start = min(start, vlim)
        tmp = tmp_path / f"ex{next(counter)}"
        tmp.mkdir()
        code, err, cols = _run(tmp, capsys, plant_seed, (lo, hi), vlim, margin, start)
        if cols is None:
            assert code == 1 and _one_error(err), err
            outcomes.append("refused")
            return
        limit = margin * SAFETY_ANGLE_LIMIT
        assert len(cols["v_a"]) == 3000
        assert float(np.max(np.abs(cols["v_a"]))) <= vlim * (1 + 1e-12)
        assert float(np.max(np.abs(cols["theta_true"]))) <= limit
        assert float(np.max(np.abs(cols["theta_raw"]))) <= limit
        assert float(np.max(np.abs(cols["theta_raw"]))) > 0.0          # it moved
        outcomes.append("excited")

    example()
    assert "excited" in outcomes, outcomes       # the draw is not all refusals: the limits were exercised


def test_a_setting_that_cannot_excite_enough_is_refused_in_one_line(tmp_path, capsys, monkeypatch) -> None:
    """A window (angle_margin × safety.angle_limit, less a count) below min_counts, and a voltage
    limit too small to move a plant with friction: one line each, exit 1, no fit."""
    monkeypatch.chdir(tmp_path)
    code, err, cols = _run(tmp_path, capsys, 1, (0.2, 3.0), 5.0, 0.08, 0.2)
    assert (code, cols) == (1, None) and _one_error(err)
    assert err[-1].startswith("rig: error: control.yaml identify.min_counts: 50 counts do not fit below the "
                             "angle window of 24 counts"), err
    code, err, cols = _run(tmp_path, capsys, 1, (0.2, 3.0), 0.05, 0.6, 0.05)
    assert (code, cols) == (1, None) and _one_error(err)
    assert err[-1].startswith("rig: error: excitation: no amplitude up to 0.05 V moved the pendulum"), err


@pytest.mark.parametrize("text, field, problem", [
    ("  voltage_limit: 20.0", "identify.voltage_limit", "20 V exceeds safety.voltage_limit 10 V"),
    ("  band_hz: [3.0, 1.0]", "identify.band_hz", "must rise"),
    ("  band_hz: [0.2, 300.0]", "identify.band_hz", "at most half the Nyquist frequency, 250 Hz"),
    ("  angle_margin: 1.2", "identify.angle_margin", "must be < 1"),
    ("  start_amplitude: 12.0", "identify.start_amplitude", "exceeds the excitation's voltage limit 10 V"),
])
def test_a_bad_identify_section_is_one_line_naming_file_and_field(tmp_path, capsys, text, field, problem) -> None:
    from rig.cli import main
    cfg = tmp_path / "cfg"
    shutil.copytree(CONFIG_DIR, cfg, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    control = cfg / "control.yaml"
    lines = control.read_text().splitlines()
    key = text.split(":")[0]
    start = lines.index(next(ln for ln in lines if ln.startswith("identify:")))
    at = next(i for i in range(start + 1, len(lines)) if lines[i].startswith(key + ":"))
    lines[at] = text
    control.write_text("\n".join(lines) + "\n")
    code = main(["identify", "--config", str(cfg), "--clock", "sim", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert str(control) in err[0] and field in err[0] and problem in err[0], err[0]


def test_band_on_the_command_line_is_identify_band_hz(tmp_path, capsys) -> None:
    """--band maps to identify.band_hz: checked like the file's."""
    from rig.cli import main
    code = main(["identify", "--clock", "sim", "--quiet", "--band", "2", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "identify.band_hz" in err[0] and "must rise" in err[0], err
