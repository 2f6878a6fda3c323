"""`rig run --live`: a real WebSocket client speaking the Foxglove protocol against the running rig.

Lockstep runs wait (--live-wait) until the client subscribes, so every tick's state can be
counted; nothing sleeps and hopes: the client reads until the data it waits for has come
or the server has closed, with generous timeouts.
"""
from __future__ import annotations

import asyncio

import numpy as np
import pytest

from rig.control.records import TICK_FIELDS
from rig.session.live import STATE_BATCH, TOPIC_STATE, TOPIC_TIMING
from rig.session.reader import load_session
from rig.session.replay import rerun

from live_client import Client, free_port, start_rig

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _finish(proc) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=180)
    return proc.returncode, out, err


def test_every_tick_state_arrives_batched_at_25_per_simulated_second(tmp_path):
    port = free_port()
    proc = start_rig(tmp_path, port, "--clock", "sim", "--duration", "3", "--out", "s.mcap")

    async def client():
        c = await Client.connect(port, proc)
        assert c.ws.subprotocol == "foxglove.sdk.v1"      # protocol v1 under the SDK's current name
        assert {TOPIC_STATE, TOPIC_TIMING, "/can/tx", "/can/rx", "/events", "/live/log"} <= set(c.channels)
        await c.subscribe(TOPIC_STATE, TOPIC_TIMING)
        await c.read_to_the_end()
        return c

    c = asyncio.run(client())
    code, out, err = _finish(proc)
    assert code == 0, err
    states = c.messages[TOPIC_STATE]
    assert states[-1].data["final"] and states[-1].data["n"] == 0          # 3000 = 75 whole batches
    assert not any(m.data["final"] for m in states[:-1])
    states = states[:-1]
    ks = [k for m in states for k in range(m.data["k0"], m.data["k0"] + m.data["n"])]
    assert ks == list(range(3000))                      # every tick once, in order, none decimated
    assert all(m.data["n"] == STATE_BATCH == len(m.data["v_a"]) for m in states)
    # log times on the session timeline: 25 messages and 1000 ticks in each simulated second
    start = states[0].log_time
    per_second = np.bincount([(m.log_time - start) // 1_000_000_000 for m in states])
    assert per_second.tolist() == [25, 25, 25]
    assert [sum(m.data["n"] for m in states if (m.log_time - start) // 10**9 == s) for s in range(3)] == [1000] * 3
    # the same values the session file logged, bit for bit (NaN as null)
    logged = load_session(tmp_path / "s.mcap").ticks
    for name in TICK_FIELDS:
        live = np.array([np.nan if v is None else v for m in states for v in m.data[name]], dtype=float)
        assert np.array_equal(live, logged[name].astype(float), equal_nan=True), name
    # timing health beside each state message: per-cycle figures and last-second histograms
    timing = c.messages[TOPIC_TIMING]
    assert len(timing) == len(states)
    last = timing[-1].data
    assert last["window_ticks"] == 1000
    assert sum(last["hist_latency"]) == sum(last["hist_cpu"]) == 1000
    assert last["cpu_us"] == pytest.approx([v * 1e6 for v in logged["cpu"][-STATE_BATCH:]])
    assert last["overruns"] == 0                         # lockstep has no deadlines


def test_tuning_takes_effect_in_the_logged_ticks_and_refusals_get_an_error_status(tmp_path):
    """Lockstep: the changes are sent before the subscription that starts the run, so they land at
    whichever early tick k the inbox has them by; the ticks before k are the untuned run's, bit for
    bit, and from k on the feedback is off."""
    from rig import runner
    from rig.config.load import load_config
    port = free_port()
    proc = start_rig(tmp_path, port, "--clock", "sim", "--duration", "3", "--out", "t.mcap", "--live-tune")

    async def client():
        c = await Client.connect(port, proc)
        assert "parameters" in c.server_info["capabilities"]
        await c.get_parameters("get")
        await c.until(lambda c: c.reply("get") is not None)
        values = {p["name"]: p["value"] for p in c.reply("get")["parameters"]}
        assert values["controller.gains"] == [940.51, 23.028] and values["controller.feedback"] is True
        await c.set_parameters("bad-range", controller__gains=[-1.0, 23.028])
        await c.set_parameters("unstable", controller__gains=[94051.0, 23.028])
        await c.set_parameters("off", controller__feedback=False)
        await c.until(lambda c: all(c.reply(i) for i in ("bad-range", "unstable", "off"))
                      and sum(s["level"] == 2 for s in c.statuses) >= 2)
        await c.subscribe(TOPIC_STATE)
        await c.until(lambda c: any(s["message"].startswith("applied") for s in c.statuses))
        await c.read_to_the_end()
        return c

    c = asyncio.run(client())
    code, out, err = _finish(proc)
    assert code == 0, err
    # refused: the unchanged value comes back, and a status at level error (2) says why
    for rid in ("bad-range", "unstable"):
        assert c.reply(rid)["parameters"] == [{"name": "controller.gains", "value": [940.51, 23.028],
                                               "type": "float64_array"}]
    errors = [s["message"] for s in c.statuses if s["level"] == 2]
    assert any("controller.gains[0]: must be >= 0, got -1.0" in m for m in errors), errors
    assert any("closed loop is unstable: pole at |z|" in m for m in errors), errors
    assert c.reply("off")["parameters"][0]["value"] is False
    # logged: the applied change with old and new value at its tick, the refusals too
    s = load_session(tmp_path / "t.mcap")
    tunes = [e["data"] for e in s.events if e["kind"] == "tune"]
    assert [(d["name"], d["old"], d["new"]) for d in tunes] == [("controller.feedback", True, False)]
    assert len([e for e in s.events if e["kind"] == "tune_refused"]) == 2
    k = tunes[0]["tick"]
    assert 0 <= k < 100
    base = runner.run(load_config().replace(loop={"clock": "sim", "duration": 3.0})).records
    for name in ("theta_d", "sensed", "v_a", "v_applied", "theta_true"):
        assert np.array_equal(s.ticks[name][:k], base[name][:k], equal_nan=True), name   # untuned before k
    v_a, v_d = s.ticks["v_a"], s.ticks["v_d"]
    assert np.all(v_a[k:] == v_d[k:])                    # feedback off from tick k on: V_a = V_d exactly
    assert np.any(base["v_a"][k:] != base["v_d"][k:])    # which the untuned run's are not
    assert "online tuning: 1 change(s) applied, 2 refused" in out
    assert "controller.feedback on → off" in out


def test_rerun_of_a_tuned_lockstep_session_applies_the_logged_changes_bit_identically(tmp_path):
    port = free_port()
    proc = start_rig(tmp_path, port, "--clock", "sim", "--duration", "4", "--out", "r.mcap", "--live-tune",
                     "--sensing", "foh+filter")

    async def client():
        c = await Client.connect(port, proc)
        # sent before the subscription that starts the run: these land at its first ticks
        await c.set_parameters("a", controller__gains=[700.0, 20.0], sensing__filter_cutoff_hz=150,
                               sensing__velocity_cutoff_hz=30.0, trajectory__frequency=2.5,
                               trajectory__amplitude=0.12)
        await c.until(lambda c: c.reply("a") is not None)
        await c.subscribe(TOPIC_STATE)
        await c.read_to_the_end()
        return c

    c = asyncio.run(client())
    code, out, err = _finish(proc)
    assert code == 0, err
    original = load_session(tmp_path / "r.mcap")
    tunes = [e["data"] for e in original.events if e["kind"] == "tune"]
    assert [d["name"] for d in tunes] == ["controller.gains", "sensing.filter_cutoff_hz", "sensing.velocity_cutoff_hz",
                                          "trajectory.frequency", "trajectory.amplitude"]
    k = tunes[-1]["tick"]
    # the reference continues at 2.5 Hz, 0.12 rad after the change (phase-continuous)
    thd = original.ticks["theta_d"][k + 1:]
    assert np.max(np.abs(thd)) == pytest.approx(0.12, rel=1e-3)
    again, cmp = rerun(original, tmp_path / "again.mcap")
    assert cmp.identical, cmp.differences
    assert [e["data"] for e in again.events if e["kind"] == "tune"] == tunes


def test_an_abrupt_disconnect_leaves_the_run_going(tmp_path):
    port = free_port()
    proc = start_rig(tmp_path, port, "--clock", "sim", "--duration", "8", "--out", "d.mcap")

    async def client():
        c = await Client.connect(port, proc)
        await c.subscribe(TOPIC_STATE, "/can/tx", "/can/rx")
        await c.until(lambda c: len(c.messages.get(TOPIC_STATE, [])) >= 1)
        c.abort()

    asyncio.run(client())
    code, out, err = _finish(proc)
    assert code == 0, err
    assert "8000 ticks (8.000 s of 8.000 s)" in out and "completed" in out
    assert load_session(tmp_path / "d.mcap").n == 8000


def test_live_only_without_a_session_file(tmp_path):
    port = free_port()
    # (no bring-up direction check: the frames counted below are the loop's alone)
    proc = start_rig(tmp_path, port, "--clock", "sim", "--duration", "1", "--no-log",
                     "--set", "direction_check.enabled=false")

    async def client():
        c = await Client.connect(port, proc)
        await c.subscribe(TOPIC_STATE, "/can/tx", "/can/rx")
        await c.read_to_the_end()
        return c

    c = asyncio.run(client())
    code, out, err = _finish(proc)
    assert code == 0, err
    assert sum(m.data["n"] for m in c.messages[TOPIC_STATE]) == 1000
    # frames at full rate: a SYNC and a command sent, an encoder answer received per tick (+ enable, shutdown)
    tx = [m.data["name"] for m in c.messages["/can/tx"]]
    rx = [m.data["name"] for m in c.messages["/can/rx"]]
    assert tx.count("sync") == rx.count("encoder_position") == 1000
    assert tx.count("amplifier_command") == 1000 + 2
    assert "session: not logged (live only" in out
    assert not list(tmp_path.rglob("*.mcap"))


def test_ctrl_c_during_the_live_wait_stops_at_once_and_finishes_the_file(tmp_path):
    # the wait for a client is outside the signal-deferred set-up: the URL is printed before it,
    # and SIGINT ends it (before, the run sat out all of --live-wait, 120 s here, and only then
    # printed the URL)
    import signal
    import subprocess
    import time
    port = free_port()
    t0 = time.monotonic()
    proc = start_rig(tmp_path, port, "--clock", "sim", "--duration", "1", "--out", "w.mcap")
    try:
        for line in proc.stderr:                  # the URL line says the writer is up and waiting
            if f"ws://127.0.0.1:{port}" in line:
                break
        else:
            raise AssertionError(f"rig exited before serving: {proc.communicate()}")
        # printed before the wait, not at its end (a bound, not a timing: the wait is 120 s)
        assert time.monotonic() - t0 < 60.0, "the URL came only after the --live-wait"
        # and the wait itself says so (a silent wait looks like a hang)
        assert proc.stderr.readline().startswith("live: waiting up to 120 s for a client to subscribe")
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)   # far less than the 120 s wait
    except subprocess.TimeoutExpired:
        exited = proc.poll()                      # None: rig itself still ran (else a child held its pipes)
        proc.kill()
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            out = err = "(pipes still held open by a child process)"
        raise AssertionError(f"SIGINT did not end --live-wait (rig's exit status then: {exited}); "
                             f"stdout {out!r}, stderr {err!r}") from None
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    # the run never reached its bus: it leaves no session file (nor a temporary one)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_live_wait_that_runs_out_says_so(tmp_path):
    import subprocess
    from live_client import RIG
    port = free_port()
    r = subprocess.run([*RIG, "run", "--clock", "sim", "--duration", "0.1", "--no-log", "--quiet", "--live",
                        f"127.0.0.1:{port}", "--live-wait", "0.3"], capture_output=True, text=True, cwd=tmp_path,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith("live: waiting up to 0.3 s"))
    assert lines[i + 1] == ("live: no client subscribed to /live/state within 0.3 s; starting the run "
                            "without one")


def test_bad_live_address_or_busy_port_is_one_line_exit_2(tmp_path):
    import socket
    import subprocess
    from live_client import RIG
    cmd = [*RIG, "run", "--clock", "sim", "--duration", "0.1", "--no-log", "--quiet", "--live"]
    r = subprocess.run([*cmd, "host:notaport"], capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "expected [HOST:]PORT" in r.stderr
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = subprocess.run([*cmd, f"127.0.0.1:{port}"], capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and f"--live 127.0.0.1:{port}: cannot serve" in r.stderr


def test_the_shipped_layout_plots_only_fields_the_live_server_sends():
    import json
    import re
    from pathlib import Path

    from rig.config.load import load_config
    from rig.session.live import STATE_SCHEMA, TIMING_SCHEMA, TOPIC_LOG
    layout = json.loads((Path(__file__).parents[1] / "docs" / "foxglove" / "rig-layout.json").read_text())
    schemas = {TOPIC_STATE: STATE_SCHEMA, TOPIC_TIMING: TIMING_SCHEMA}
    vlim = load_config().control.safety.voltage_limit
    seen = set()
    for panel, config in layout["configById"].items():
        if panel.startswith("Plot!"):
            paths = [p["value"] for p in config["paths"]] + ([config["xAxisPath"]["value"]] if "xAxisPath" in config else [])
            for value in paths:
                if re.fullmatch(r"-?[0-9.]+", value):               # a reference line: the clamp
                    assert abs(float(value)) == vlim, value
                    continue
                topic, _, rest = value.partition(".")
                node = schemas[topic]
                for part in re.sub(r"\[:\]$", "", rest).split("."):
                    node = node["properties"][part]
                seen.add(topic)
        elif panel.startswith("RosOut!"):
            assert config["topicToRender"] == TOPIC_LOG
    assert seen == {TOPIC_STATE, TOPIC_TIMING}
    assert any(p.startswith("Parameters!") for p in layout["configById"])
