"""SIGINT/SIGTERM from the first instruction of `rig` and `sim-device`: exit 128 + signal, one
line, never a traceback; a session file opened before the signal is finished.

The processes are signalled once their first handler is in place (read from /proc/PID/status,
not guessed with a sleep), then after increasing delays that land in the imports, the config
load and the device start-up, whatever the machine's load; each outcome is checked in full.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from rig.startup import SignalInterrupt, deferred_signals, install_startup_handlers

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")


def _caught(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return int(line.split()[1], 16)
    return 0


def _wait_handlers(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Until SIGTERM is caught: Python catches SIGINT by itself, SIGTERM only our handler does."""
    deadline = time.monotonic() + timeout
    while not _caught(proc.pid) & (1 << (signal.SIGTERM - 1)):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the handler was never installed"
        time.sleep(0.001)


def _signalled(argv: list[str], sig: int, delay: float, tmp_path: Path) -> tuple[int, str, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", *argv], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _wait_handlers(proc)
        time.sleep(delay)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, out, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("delay", [0.0, 0.1, 0.4])
def test_rig_signal_during_start_up(tmp_path, sig: int, delay: float) -> None:
    code, out, err = _signalled(["rig.cli", "run", "--clock", "sim", "--duration", "300", "--quiet", "--no-log"],
                                sig, delay, tmp_path)
    assert code == 128 + sig, (code, out, err)
    assert "Traceback" not in err and "Traceback" not in out, err
    if "Ctrl-C stops safely" in err:
        # it got as far as the loop: the loop's own stop (amplifier disabled, summary)
        assert "shutdown: amplifier disabled" in out, out
    else:
        assert out == "" and err.count("\n") == 1, err
        name = "SIGINT" if sig == signal.SIGINT else "SIGTERM"
        assert err.startswith("rig: ") and name in err, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sim_device_signal_during_start_up(tmp_path, sig: int) -> None:
    code, out, err = _signalled(["rig.sim_device.cli", "--iface", "virtual:startup", "--clock", "sim"], sig, 0.0,
                                tmp_path)
    assert "Traceback" not in err, err
    if "serving on" in err:
        assert code == 0, err                 # serving: a signal is the clean stop
    else:
        assert code == 128 + sig and err.count("\n") == 1 and err.startswith("sim-device: "), (code, err)


def test_signal_after_the_session_opened_finishes_the_file(tmp_path, monkeypatch, capsys) -> None:
    """A signal between opening the session writer and the loop taking over: one line, 143, and
    the writer closed; the run never reached its bus, so it leaves no file (issue 23), nor a
    temporary one."""
    from rig.cli import main
    from rig.commands import run as run_cmd
    from rig.session.reader import load_session

    def interrupted(*args, **kwargs):
        raise SignalInterrupt(signal.SIGTERM)

    monkeypatch.setattr(run_cmd, "execute", interrupted)
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        path = tmp_path / "s.mcap"
        code = main(["run", "--clock", "sim", "--duration", "1", "--quiet", "--out", str(path)])
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    err = capsys.readouterr().err
    assert code == 143 and err == "rig: stopped by SIGTERM\n", err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_deferred_signal_is_delivered_after_the_block() -> None:
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    install_startup_handlers()
    bound = None
    try:
        with pytest.raises(SignalInterrupt) as exc:
            with deferred_signals():
                os.kill(os.getpid(), signal.SIGTERM)
                bound = "assigned"              # the signal cannot land before this
        assert exc.value.signum == signal.SIGTERM and bound == "assigned"
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_during_the_boot_up_wait_stops_at_once(tmp_path, sig: int, code: int) -> None:
    """No device on the bus and a long startup_timeout: the boot-up wait looks at the stop
    request every 50 ms, so the run ends with 128 + signal, not after the timeout with 'no boot-up'."""
    from tests.helpers import config_dir_copy
    config = config_dir_copy(tmp_path, control={"loop": {"startup_timeout": 60.0}})
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", "--iface", "virtual:nobody-here",
                             "--clock", "sim", "--duration", "1", "--no-log", "--quiet", "--config", str(config)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    line = proc.stderr.readline()            # the start line: the loop is past start-up, waiting for boot-up
    assert line.startswith("rig run: "), line + proc.stderr.read()
    t0 = time.monotonic()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=50)
    assert proc.returncode == code, err
    assert time.monotonic() - t0 < 30, "waited out the startup timeout"
    assert "no boot-up" not in out + err and "Traceback" not in err, out + err


@pytest.mark.parametrize("where", ["embedded", "embedded:virtual"])
def test_a_signal_while_the_simulated_device_is_built_still_shuts_every_bus(monkeypatch, where: str) -> None:
    """The bus exists, the device is being made when the signal lands: the bus is shut down on the
    way out (before, it was left to the garbage collector, whose "InProcessBus was not properly shut
    down" line broke the one-line exit under load)."""
    import can

    from rig import runner
    from rig.config.load import load_config

    made: list[can.BusABC] = []
    real_init = can.BusABC.__init__

    def spy(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        made.append(self)

    def interrupted(*args, **kwargs):
        raise SignalInterrupt(signal.SIGTERM)

    monkeypatch.setattr(can.BusABC, "__init__", spy)
    monkeypatch.setattr(runner, "InlineDevice" if where == "embedded" else "DeviceRunner", interrupted)
    with pytest.raises(SignalInterrupt):
        with runner.rig_bus(load_config().replace(loop={"clock": "sim", "duration": 2.5}), where):
            raise AssertionError("the device was never made: no bus may be yielded")
    assert len(made) == (1 if where == "embedded" else 2)
    assert all(bus._is_shutdown for bus in made)


def test_a_signal_raised_inside_a_weakref_callback_is_delivered_again() -> None:
    """A Ctrl-C whose handler runs inside a weakref callback (matplotlib's, while a report saves a
    figure) cannot raise there: Python prints "Exception ignored" and drops it. The start-up
    handlers' unraisablehook delivers it again once the callback has returned, so the process is
    interrupted with no traceback. (The callback calls the installed handler itself, which is
    exactly what a signal landing there does.)"""
    code = textwrap.dedent('''
        import signal, sys, time, weakref
        from rig.startup import install_startup_handlers
        install_startup_handlers()
        class A: pass
        def callback(ref):
            signal.getsignal(signal.SIGINT)(signal.SIGINT, None)
        a = A(); r = weakref.ref(a, callback)
        try:
            del a
            deadline = time.monotonic() + 30.0          # liveness only: it is interrupted long before
            while time.monotonic() < deadline:
                pass
            sys.exit(3)
        except KeyboardInterrupt as exc:
            print(type(exc).__name__, exc.signum)
            sys.exit(130)
    ''')
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert (done.returncode, done.stdout.strip(), done.stderr) == (130, "SignalInterrupt 2", "")
