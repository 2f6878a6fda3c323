"""Each bad input of issue 11, one at a time: refused before anything starts, exit 2, one line
naming the file and the field (or the YAML line), each with its own reason. And the default
config passes every check, so none of them is a check that cannot pass."""
from __future__ import annotations

import re
import time

import pytest

from rig.cli import main
from rig.analysis.stability import stability_problem
from rig.config.load import load_config
from rig.drivers.profiles.rig_nodes.protocol import IdUse, check_id_collisions, layout_id_uses, node_id_uses
from rig.analysis.margins import closed_loop_poles, loop_margin
from tests.helpers import config_dir_copy

RUN = ["run", "--clock", "sim", "--duration", "0.2", "--quiet", "--no-log"]


def refused(capsys, d, *extra: str) -> str:
    code = main([*RUN, "--config", str(d), *extra])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and err.count("\n") == 1, (code, out, err)
    assert "Ctrl-C stops" not in err
    return err


def write(d, name: str, data: bytes) -> None:
    (d / name).write_bytes(data)


# ------------------------------------------------------------------ the YAML itself

@pytest.mark.parametrize("name, data, expect", [
    ("control.yaml", b"loop:\n  period: \xff\xfe0.001\n", r"control\.yaml: line 2: not UTF-8 text \(byte 0xFF"),
    ("rig.yaml", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR", r"rig\.yaml: line 3: binary file \(NUL byte at offset 8\)"),
    ("sim.yaml", b"faults: " + b"[" * 40 + b"]" * 40 + b"\n", r"sim\.yaml: line 1: nested deeper than 32"),
    # libyaml's own limit may speak first for very deep flow nesting: one line all the same
    ("sim.yaml", b"faults: " + b"[" * 5000 + b"]" * 5000 + b"\n",
     r"sim\.yaml: line 1: (nested deeper than 32|invalid YAML: exceeded maximum nesting depth)"),
    ("control.yaml", b"", r"control\.yaml: empty file"),
    ("control.yaml", b"# all defaults?\n", r"control\.yaml: empty file"),
    ("can.yaml", b"- just\n- a list\n", r"can\.yaml: top level must be a mapping"),
    ("sim.yaml", b"x: !!python/object/apply:os.system ['true']\n", r"sim\.yaml: line 1: invalid YAML: could not determine"),
])
def test_unusable_file(tmp_path, capsys, name, data, expect) -> None:
    d = config_dir_copy(tmp_path)
    write(d, name, data)
    assert re.search(expect, refused(capsys, d))


def test_alias_bomb_is_refused_fast_and_quoted_short(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path)
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    text = (d / "control.yaml").read_text().replace("  voltage_limit: 10.0", "  voltage_limit: *a8")
    write(d, "control.yaml", ("\n".join(lines) + "\n" + text).encode())
    t = time.perf_counter()
    err = refused(capsys, d)
    assert time.perf_counter() - t < 30          # liveness only; 9^9 values were never built
    assert re.search(r"control\.yaml: line \d+: aliases expand to more than 20000 values", err) and len(err) < 200


def test_small_alias_into_a_field_quotes_at_most_80_characters(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path)
    text = (d / "control.yaml").read_text()
    text = "big: &big [" + ", ".join(["123456789"] * 300) + "]\n" + text.replace("  voltage_limit: 10.0",
                                                                                "  voltage_limit: *big")
    write(d, "control.yaml", text.encode())
    err = refused(capsys, d)
    assert "control.yaml: big: unknown key" in err and len(err) < 400, err


@pytest.mark.parametrize("name, old, new, expect", [
    ("control.yaml", "  gains: [940.51, 23.028]", "  gains: [940.51, 23.028]\n  gains: [0, 0]",
     r"control\.yaml: line 1\d: duplicate key 'gains' \(first on line 1\d\)"),
    ("control.yaml", "  voltage_limit: 10.0", "  voltage_limit: 10.0\n  voltage_limit: 12.0",
     r"duplicate key 'voltage_limit'"),
    ("rig.yaml", "  J: 0.0042", "  J: 0.0042\n  J: 0.42", r"rig\.yaml: line \d+: duplicate key 'J'"),
    ("control.yaml", "  amplitude: 0.1", "  amplitude: " + "9" * 400, r"control\.yaml: line \d+: integer of 400 digits"),
    ("control.yaml", "  amplitude: 0.1", "  amplitude: 1.0e+400", r"trajectory\.amplitude: must be a finite number"),
])
def test_duplicate_keys_and_huge_numbers(tmp_path, capsys, name, old, new, expect) -> None:
    d = config_dir_copy(tmp_path)
    text = (d / name).read_text()
    assert old in text
    write(d, name, text.replace(old, new).encode())
    assert re.search(expect, refused(capsys, d))


# ------------------------------------------------------------------ keys and sections

@pytest.mark.parametrize("edit, expect", [
    ({"rig": {"extra": 1}}, r"rig\.yaml: extra: unknown key"),
    ({"control": {"controller": {"gains": None}}}, r"control\.yaml: controller\.gains: expected a list"),
    ({"control": {"loops": {}}}, r"control\.yaml: loops: unknown key"),
    ({"can": {"frames": {"sync": {"cob_id": 0x080, "sender": "master", "when": "x",
                                  "fields": [{"name": "counter", "type": "u8", "unit_": "x"}]}}}},
     r"can\.yaml: frames\.sync\.fields\[0\]\.unit_: unknown key"),
])
def test_unknown_keys_everywhere(tmp_path, capsys, edit, expect) -> None:
    assert re.search(expect, refused(capsys, config_dir_copy(tmp_path, **edit)))


@pytest.mark.parametrize("section", ["loop", "controller", "sensing", "trajectory", "safety"])
def test_every_control_section_is_required(tmp_path, capsys, section) -> None:
    d = config_dir_copy(tmp_path)
    import yaml
    data = yaml.safe_load((d / "control.yaml").read_text())
    del data[section]
    write(d, "control.yaml", yaml.safe_dump(data).encode())
    assert f"control.yaml: {section}: missing required key" in refused(capsys, d)


def test_missing_gains_are_refused_not_zero(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path)
    text = (d / "control.yaml").read_text()
    write(d, "control.yaml", re.sub(r"\n  gains: .*", "", text).encode())
    assert "control.yaml: controller.gains: missing required key" in refused(capsys, d)


# ------------------------------------------------------------------ physics before the first SYNC

@pytest.mark.parametrize("edit, expect", [
    ({"rig": {"plant": {"J": 1e308}}}, r"rig\.yaml: plant\.J: must be <= 10, got 1e\+308"),
    ({"rig": {"plant": {"Ra": 1e308}}}, r"rig\.yaml: plant\.Ra: must be <= 10000, got 1e\+308"),
    ({"rig": {"plant": {"b": -0.1}}}, r"rig\.yaml: plant\.b: must be >= 0, got -0\.1"),
    ({"rig": {"plant": {"Kb": 0}}}, r"rig\.yaml: plant\.Kb: must be > 1e-05, got 0"),
    ({"rig": {"plant": {"l": 5e-324}}}, r"rig\.yaml: plant\.l:"),
    ({"rig": {"plant": {"g": 1e6}}}, r"rig\.yaml: plant\.g:"),
    ({"rig": {"plant": {"m": 0}}}, r"rig\.yaml: plant\.m:"),
    ({"rig": {"plant": {"Ki": 100}}}, r"rig\.yaml: plant\.Ki:"),
    ({"can": {"frames": {"amplifier_command": {"fields": [
        {"name": "controlword", "type": "u16"}, {"name": "voltage", "type": "i16", "scale": 1000.0}]}}}},
     r"control\.yaml: safety\.voltage_limit: the amplifier command's resolution 1000 V/bit .* coarser than 0\.01"),
    ({"control": {"trajectory": {"amplitude": 1e308}}}, r"control\.yaml: trajectory\.amplitude: must be <= 3\.14159, got 1e\+308"),
    ({"control": {"trajectory": {"amplitude": 0.6}}}, r"trajectory\.amplitude: 0\.6 rad reaches safety\.angle_limit"),
    ({"control": {"loop": {"settle_time": 1e308}}}, r"control\.yaml: loop\.settle_time: must be in \[0"),
    ({"control": {"loop": {"settle_time": 10.0}}}, r"loop\.settle_time: 10 s must be shorter than loop\.duration"),
    ({"control": {"sensing": {"filter_cutoff_hz": 1e-300}}}, r"sensing\.filter_cutoff_hz: must be >= 0\.01, got 1e-300"),
    ({"control": {"sensing": {"velocity_cutoff_hz": 1e-9}}}, r"sensing\.velocity_cutoff_hz: must be >= 0\.01"),
    ({"control": {"sensing": {"velocity_cutoff_hz": 500.0}}}, r"velocity_cutoff_hz: 500 Hz must be below the Nyquist"),
    ({"sim": {"initial_angle": 1e7}}, r"sim\.yaml: initial_angle: must be <= 3\.14159, got 10000000\.0"),
    ({"control": {"loop": {"cpu": 10 ** 30}}}, r"control\.yaml: line 1\d: integer 1000000000000000000000000000000 is out of range \(more than 64 bits\)"),
    ({"control": {"loop": {"cpu": 4096}}}, r"control\.yaml: loop\.cpu: 4096 is not a CPU of this machine"),
    ({"control": {"loop": {"duration": 1e12}}}, r"control\.yaml: loop\.duration: 1e\+12 s is 1e\+15 ticks"),
    ({"sim": {"quantiser": "round"}}, r"sim\.yaml: quantiser: 'round' disagrees with control\.yaml "
                                      r"sensing\.encoder_quantiser 'floor'"),
    ({"sim": {"voltage_limit": 5.0}}, r"sim\.yaml: voltage_limit: the 5 V amplifier rail is below control\.yaml "
                                      r"safety\.voltage_limit 10 V"),
    ({"control": {"sensing": {"scheme": "foh+filter", "filter_cutoff_hz": 25.0}}},
     r"control\.yaml: controller\.gains: the sampled closed loop is unstable: pole at \|z\| = 1\.00\d+ >= 1 "
     r"\(foh\+filter, .*filter_cutoff_hz 25.*\); --allow-unstable runs it anyway$"),
    ({"control": {"controller": {"gains": [940.51, 2302.8]}}}, r"the sampled closed loop is unstable: pole at \|z\| = 1\.37"),
    ({"control": {"sensing": {"scheme": "kalman"}, "controller": {"gains": [940.51, 265.0]}}},
     r"control\.yaml: controller\.gains: the sampled closed loop is unstable: pole at \|z\| = 1\.13\d+ >= 1 "
     r"\(kalman, K = \[940\.51, 265\], T = 1 ms, kalman_input_noise_v 0\.1, kalman_disturbance_rate_v 1, foh_lead 0\.5\); "
     r"--allow-unstable runs it anyway$"),
    ({"control": {"sensing": {"scheme": "edge"}, "controller": {"gains": [940.51, 600.0]}}},
     r"control\.yaml: controller\.gains: the sampled closed loop is unstable: pole at \|z\| = 1\.02\d+ >= 1 "
     r"\(edge, checked as its zoh loop, K = \[940\.51, 600\], .*velocity_cutoff_hz 40\)"),
])
def test_physics_refused_before_the_first_sync(tmp_path, capsys, edit, expect) -> None:
    assert re.search(expect, refused(capsys, config_dir_copy(tmp_path, **edit)))


@pytest.mark.parametrize("value", ["1e12", "1e308"])
def test_huge_duration_on_the_command_line(capsys, value) -> None:
    code = main(["run", "--clock", "sim", "--duration", value, "--quiet", "--no-log"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "duration:" in err and "at most 3600000" in err, err


def test_the_25_hz_filter_is_refused_on_the_command_line_too_unless_allowed(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path, control={"sensing": {"filter_cutoff_hz": 25.0}})
    assert main([*RUN, "--config", str(d)]) == 0                  # foh: the filter is not in the loop
    capsys.readouterr()
    assert "unstable" in refused(capsys, d, "--sensing", "zoh+filter")
    code = main([*RUN, "--config", str(d), "--sensing", "zoh+filter", "--allow-unstable"])
    assert code in (0, 1) and "shutdown: amplifier disabled" in capsys.readouterr().out


def test_experiment_refuses_an_unstable_scheme_before_the_first_run(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path, control={"sensing": {"filter_cutoff_hz": 25.0}})
    exp = tmp_path / "exp.yaml"
    exp.write_text(f"schemes: [zoh, foh+filter]\nduration: 0.2\nclock: sim\nconfig: {d}\n"
                   f"output: {tmp_path / 'out'}\niface: null\npause: 0.0\n")
    code = main(["experiment", str(exp), "--quiet"])
    out, err = capsys.readouterr()
    assert code == 2 and "unstable" in err and err.count("\n") == 1 and not (tmp_path / "out").exists(), err


def test_the_default_config_passes_every_check() -> None:
    cfg = load_config()
    assert cfg.defaults == ()
    assert stability_problem(cfg) is None
    for scheme in ("zoh", "foh", "zoh+filter", "foh+filter"):
        poles = closed_loop_poles(cfg.replace(sensing={"scheme": scheme}))
        assert 0.9 < max(abs(poles)) < 0.96, scheme        # the LQR loop's -50 ± 41j /s poles, e^{sT}
    assert 0.9 < max(abs(closed_loop_poles(cfg.replace(sensing={"scheme": "kalman"})))) < 0.99
    edge = closed_loop_poles(cfg.replace(sensing={"scheme": "edge"}))         # checked as its zoh loop
    assert list(edge) == list(closed_loop_poles(cfg.replace(sensing={"scheme": "zoh"})))


def test_pole_model_and_phase_margin_agree() -> None:
    """One model: the closed loop is unstable exactly where the phase margin goes negative."""
    cfg = load_config()
    c = cfg.control
    for fc in (20.0, 25.0, 28.0, 30.0, 35.0, 50.0, 200.0):
        for scheme in ("zoh+filter", "foh+filter"):
            unstable = max(abs(closed_loop_poles(cfg.replace(sensing={"scheme": scheme, "filter_cutoff_hz": fc})))) >= 1
            pm = loop_margin(cfg.plant, c.loop.period, c.controller.gains, scheme, c.sensing.foh_lead, fc,
                             c.sensing.filter_damping, c.sensing.velocity_cutoff_hz).phase_margin_deg
            assert unstable == (pm <= 0), (scheme, fc, pm)


# ------------------------------------------------------------------ can.yaml

@pytest.mark.parametrize("edit, expect", [
    ({"frames": {"amplifier_status": {"fields": [{"name": "statusword", "type": "u16"},
                                                 {"name": "voltage", "type": "i16"}]}}},
     r"frames: amplifier_status\.fields: must be statusword, current, voltage in this order"),
    ({"frames": {"encoder_position": {"fields": [{"name": "position", "type": "u8"},
                                                 {"name": "sync_counter", "type": "u8"},
                                                 {"name": "status", "type": "u8"}]}}},
     r"frames: encoder_position\.fields\[0\] \(position\): type 'u8', must be i16 or i32"),
    ({"frames": {"amplifier_emcy": {"fields": [{"name": "error_code", "type": "bytes0"},
                                               {"name": "error_register", "type": "u8"},
                                               {"name": "vendor", "type": "bytes5"}]}}},
     r"frames\.amplifier_emcy\.fields\[0\]\.type: expected 'u8', .* or 'bytes8', got 'bytes0'"),
    ({"frames": {"encoder_heartbeat": {"fields": []}}}, r"frames\.encoder_heartbeat\.fields: needs at least 1 item\(s\), got 0"),
    ({"nodes": {"encoder": 0x20}}, r"nodes\.encoder: node id 0x20 is also amplifier's|nodes\.amplifier: node id 0x20"),
    ({"frames": {"sim_truth": {"cob_id": 0x5A0}}}, r"frame sim_truth and amplifier SDO response \(0x580\+node\) share CAN id 0x5A0"),
    ({"frames": {"sim_truth": {"cob_id": 0x610}}}, r"encoder SDO request \(0x600\+node\)"),
    ({"frames": {"encoder_heartbeat": {"cob_id": 0x711}}}, r"frame encoder_heartbeat has CAN id 0x711, but encoder heartbeat \(0x700\+node\) is 0x710"),
    ({"frames": {"sync": {"cob_id": 0x190}}}, r"share CAN id 0x190"),
    ({"encoder_counts_per_rev": 10 ** 12}, r"encoder_counts_per_rev: must be <= 16777216, got 1000000000000"),
    ({"encoder_counts_per_rev": 0}, r"encoder_counts_per_rev: must be >= 4, got 0"),
])
def test_bad_can_layout(tmp_path, capsys, edit, expect) -> None:
    err = refused(capsys, config_dir_copy(tmp_path, can=edit))
    assert "can.yaml" in err and re.search(expect, err), err


def test_collision_check_is_a_function_a_profile_can_call() -> None:
    """A CiA 402 drive profile declares its own PDOs and nodes; the same rule applies."""
    nodes = {"drive": 0x05}
    uses = node_id_uses(nodes) + [IdUse(0x185, "frame drive_tpdo1", "frame drive_tpdo1"),
                                  IdUse(0x205, "frame drive_rpdo1", "frame drive_rpdo1")]
    assert check_id_collisions(uses) is None
    assert "share CAN id 0x585" in check_id_collisions(uses + [IdUse(0x585, "frame x", "frame x")])
    lay = load_config().layout
    assert check_id_collisions(layout_id_uses(lay.nodes.as_dict(), lay.spec.frames)) is None


def test_rig_gains_designs_gains_a_config_lacks(tmp_path, capsys) -> None:
    d = config_dir_copy(tmp_path)
    text = (d / "control.yaml").read_text()
    write(d, "control.yaml", re.sub(r"\n  gains: .*", "", text).encode())
    assert main(["gains", "--config", str(d)]) == 0
    out = capsys.readouterr().out
    assert "put into control.yaml:  controller: {gains: [940.51, 23.028]}" in out and "currently configured: none" in out
    assert "controller.gains: missing required key" in refused(capsys, d)


def test_the_simulated_amplifier_reports_in_the_layouts_scale(tmp_path) -> None:
    """A can.yaml that changes the status voltage to 10 mV/bit: the device packs in that scale, so the
    rig reads the voltage it applied (not 10x it)."""
    from rig.runner import run
    d = config_dir_copy(tmp_path, can={"frames": {"amplifier_status": {"fields": [
        {"name": "statusword", "type": "u16"}, {"name": "current", "type": "i16", "scale": 0.01},
        {"name": "voltage", "type": "i16", "scale": 0.01}]}}})
    cfg = load_config(d).replace(loop={"clock": "sim", "duration": 0.3})
    rec = run(cfg).records
    va, vapp = rec["v_a"][:-1], rec["v_applied"][1:]       # a status reports the previous tick's command
    ok = ~(vapp != vapp)
    assert ok.sum() > 250
    assert abs(vapp[ok] - va[ok]).max() <= 0.0055 + 1e-9     # half a 10 mV status step + half a 1 mV command step


@pytest.mark.parametrize("value, expect", [(3, r"rig\.yaml: hardware: expected a string, got 3"),
                                           ("nosuch", r"rig\.yaml: hardware: ")])
def test_hardware_profile_name_is_checked(tmp_path, capsys, value, expect) -> None:
    assert re.search(expect, refused(capsys, config_dir_copy(tmp_path, rig={"hardware": value})))
