"""rig report / replay / experiment on known lockstep sessions."""
from __future__ import annotations

import math
import re
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from rig.cli import main
from rig.session import schema as S
from rig.session.reader import load_session
from rig.session.replay import offline_sensing
from tests.test_session import record_session

DURATION = 3.0     # settle_time 2 s + two whole 2 Hz cycles


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    d = tmp_path_factory.mktemp("sessions")
    out = {}
    for scheme in ("zoh", "foh"):
        record_session(d / f"{scheme}.mcap", duration=DURATION, scheme=scheme)
        out[scheme] = d / f"{scheme}.mcap"
    return out


def independent_error(path: Path) -> np.ndarray:
    """The steady-state encoder error, from the file via the mcap library and the schema's own
    CDR decoder (mcap-ros2-support), without rig's code."""
    from mcap_ros2.decoder import DecoderFactory
    with open(path, "rb") as f:
        rows = [vars(d) if not hasattr(d, "__slots__") else {k: getattr(d, k) for k in d.__slots__}
                for _, _, _, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    topics=[S.TOPIC_TICK])]
    n = len(rows)
    T, settle, freq = 1e-3, 2.0, 2.0                         # configs/control.yaml
    cycles = math.floor((n * T - settle) * freq + 1e-9)
    per_cycle = round(1 / (freq * T))
    e = np.array([r["theta_d"] - r["theta_raw"] for r in rows[n - cycles * per_cycle:]])
    assert cycles == 2 and len(e) == 1000
    return e


def table_rows(report: str) -> dict[str, list[str]]:
    rows = {}
    for line in report.splitlines():
        if line.startswith("| ") and not line.startswith("| session"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells
    return rows


def test_report_table_matches_the_logged_arrays(sessions, tmp_path, capsys) -> None:
    out = tmp_path / "rep"
    assert main(["report", str(sessions["zoh"]), str(sessions["foh"]), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    report = (out / "report.md").read_text()
    rows = table_rows(report)
    paper3 = {"zoh": "2.0286", "foh": "1.5693"}
    paper4 = {"zoh": "3.3404", "foh": "2.7345"}
    spectra = {}
    for scheme in ("zoh", "foh"):
        e = independent_error(sessions[scheme])
        pp = (e.max() - e.min()) / 0.2 * 100
        rms = math.sqrt(float(np.mean(e * e)))
        cells = rows[scheme]
        assert cells[1] == scheme and cells[2] == "sim" and cells[4] == str(int(DURATION * 1000))
        assert cells[5] == "2"                                   # cycles
        assert cells[6] == f"{pp:.4f}"                           # peak-to-peak % (encoder)
        assert cells[8] == f"{rms:.3e}"
        assert cells[9] == "0" and cells[10] == "0"              # missed deadlines, lost frames (lockstep)
        assert cells[11] == paper3[scheme] and cells[12] == paper4[scheme]
        assert f"| {scheme} | {scheme} |" in printed
        spectra[scheme] = np.abs(np.fft.rfft(e - e.mean()))
    # Fig. 8: the 2 Hz bin is bin 2 of a two-cycle window
    sup = (1 - spectra["foh"][2] / spectra["zoh"][2]) * 100
    m = re.search(r"suppressed by \*\*(-?[0-9.]+) %\*\*", report)
    assert m and m.group(1) == f"{sup:.1f}"
    for fig in ("fig8_dft.png", "time_plots.png"):
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"]({fig})" in report


def test_report_of_the_same_sessions_reproduces_exactly(sessions, tmp_path) -> None:
    texts = []
    for _ in range(2):        # the same output folder (--force replaces the first): the report quotes its own
        # command line, -o included
        assert main(["report", str(sessions["zoh"]), str(sessions["foh"]), "-o", str(tmp_path / "a"), "--force"]) == 0
        texts.append((tmp_path / "a" / "report.md").read_bytes())
    assert texts[0] == texts[1]
    assert f"`rig report {sessions['zoh']} {sessions['foh']} -o {tmp_path / 'a'}`".encode() in texts[0]


def test_report_rejects_a_file_that_is_not_a_session(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not mcap at all")
    assert main(["report", str(bad), "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.mcap: not a rig session file" in err


def test_replay_to_virtual_emits_the_logged_frames_in_order(sessions) -> None:
    logged = load_session(sessions["foh"], frames=True).frames
    with can.Bus(interface="virtual", channel="replay-test", receive_own_messages=False) as listener:
        assert main(["replay", str(sessions["foh"]), "--to", "virtual:replay-test", "--speed", "0"]) == 0
        got = []
        while (m := listener.recv(0)) is not None:
            got.append(m)
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == \
        [(f.arbitration_id, f.data, f.extended) for f in logged]


def test_replay_only_the_rigs_frames(sessions) -> None:
    logged = load_session(sessions["zoh"], frames=True).frames
    with can.Bus(interface="virtual", channel="replay-tx", receive_own_messages=False) as listener:
        assert main(["replay", str(sessions["zoh"]), "--to", "virtual:replay-tx", "--speed", "0",
                     "--frames", "tx"]) == 0
        got = []
        while (m := listener.recv(0)) is not None:
            got.append((m.arbitration_id, bytes(m.data)))
    assert got == [(f.arbitration_id, f.data) for f in logged if f.tx]


def test_rerun_of_a_lockstep_session_is_bit_for_bit(sessions, capsys) -> None:
    assert main(["replay", str(sessions["foh"]), "--rerun"]) == 0
    assert "identical" in capsys.readouterr().out


def test_offline_sensing_on_the_logged_encoder_stream(sessions, capsys) -> None:
    s = load_session(sessions["zoh"])
    res = offline_sensing(s, ("zoh", "foh"))
    by = {r.scheme: r for r in res.rows}
    assert by["zoh"].reproduces_logged is True and by["foh"].reproduces_logged is None
    # ZOH's sensed angle is the sample itself: its error against the true angle mid-hold, by hand
    raw, true = s.ticks["theta_raw"], s.ticks["theta_true"]
    w = slice(s.n - 1000, s.n - 1)                  # the last row has no next true sample
    err = raw[w] - 0.5 * (true[w] + true[w.start + 1:w.stop + 1])
    assert by["zoh"].vs_true_pp == pytest.approx((err.max() - err.min()) / 0.2 * 100, rel=1e-12)
    assert main(["replay", str(sessions["zoh"]), "--sensing", "all"]) == 0
    out = capsys.readouterr().out
    assert "reproduces the logged sensed angle exactly" in out and "foh+filter" in out


def test_experiment_runs_every_scheme_and_reports(tmp_path, capsys) -> None:
    exp = tmp_path / "table4.yaml"
    exp.write_text(f"schemes: [zoh, foh, zoh+filter, foh+filter]\nduration: 2.5\nclock: sim\n"
                   f"output: {tmp_path / 'out'}\n")
    assert main(["experiment", str(exp), "--quiet"]) == 0
    out = capsys.readouterr().out
    files = sorted((tmp_path / "out" / "sessions").glob("*.mcap"))
    assert [f.name for f in files] == ["01_zoh.mcap", "02_foh.mcap", "03_zoh-filter.mcap", "04_foh-filter.mcap"]
    rows = table_rows((tmp_path / "out" / "report.md").read_text())
    assert [r[1] for r in rows.values()] == ["zoh", "foh", "zoh+filter", "foh+filter"]
    assert "[4/4] foh+filter: completed" in out and "report: " in out
    assert all(load_session(f).complete for f in files)


def test_experiment_config_is_strict(tmp_path, capsys) -> None:
    exp = tmp_path / "bad.yaml"
    exp.write_text("schemes: [zoh, cubic]\n")
    assert main(["experiment", str(exp)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad.yaml: schemes[1]: unknown sensing scheme 'cubic'" in err
    exp.write_text("scheme: [zoh]\n")
    assert main(["experiment", str(exp)]) == 2
    assert "bad.yaml: scheme: unknown key" in capsys.readouterr().err


def test_the_shipped_table4_config_loads() -> None:
    from rig.session.experiment import load_experiment
    exp = load_experiment(Path(__file__).resolve().parents[1] / "configs" / "table4.yaml")
    assert exp.schemes == ("zoh", "foh", "zoh+filter", "foh+filter")


def test_run_no_log_writes_nothing(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--clock", "sim", "--duration", "0.2", "--quiet", "--no-log"]) == 0
    assert "session:" not in capsys.readouterr().out and not (tmp_path / "sessions").exists()
    assert main(["run", "--clock", "sim", "--duration", "0.2", "--quiet", "--sensing", "zoh+filter"]) == 0
    files = list((tmp_path / "sessions").glob("*_zoh-filter.mcap"))
    assert len(files) == 1 and load_session(files[0]).n == 200


def test_report_spectrum_is_the_one_sided_amplitude_of_the_logged_error(sessions) -> None:
    """The report's Fig. 8 spectrum, against the DFT sums of the error read without rig's code:
    each bin 2|X_k|/N, the Nyquist bin |X_{N/2}|/N (it has no mirror image)."""
    from rig.session.report import encoder_spectrum, session_figures
    path = sessions["foh"]
    fig = session_figures(load_session(path))
    spec = encoder_spectrum(fig)
    e = independent_error(path)
    n = np.arange(len(e))
    d = e - e.mean()
    nyquist = abs(np.sum(d * (-1.0) ** n)) / len(e)
    k = fig.cycles                                           # the reference frequency's bin
    at_ref = 2.0 * abs(np.sum(d * np.exp(-2j * math.pi * k * n / len(e)))) / len(e)
    assert spec.freqs[-1] == pytest.approx(500.0) and spec.freqs[k] == pytest.approx(2.0)
    assert spec.amplitude[-1] == pytest.approx(nyquist, rel=1e-9, abs=1e-15)
    assert spec.amplitude[k] == pytest.approx(at_ref, rel=1e-9)
