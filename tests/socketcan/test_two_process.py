"""The rig and the simulated device as separate processes on a kernel CAN bus (vcan).

Run inside the vcan VM by `bash .ci/socketcan` (skipped with the reason where the kernel has
no SocketCAN). The guest CPU is emulated, so every timeout here is generous and only
reached when a test is about to fail; nothing waits a fixed time for something to happen.

`sim-device` runs as its own process (``python -m rig.sim_device.cli``), except in the SIGKILL
tests, which are run many times in a row under load (``.ci/kill-under-load``) and fork it from
the test process (:class:`ForkedSimDevice`, the same ``rig.sim_device.cli.main``). The lockstep
comparison runs `rig` through its real entry point too (``python -m rig.cli``); the other
tests fork the already-imported test process and call ``rig.cli.main`` in the child — a
separate process with its own sockets and PID (SIGKILL-able), minus the ~40 s the guest
needs to import scipy for each fresh interpreter.
"""
from __future__ import annotations

import importlib
import multiprocessing as mp
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import yaml
import pytest

from rig.drivers.profiles.rig_nodes.amplifier import AmplifierDriver
from rig.drivers.bus import open_bus
from rig.drivers.profiles.rig_nodes.encoder import EncoderDriver
from rig.drivers.profiles.rig_nodes.master import Master
from rig.drivers.canopen_ids import EMCY_MASTER_LOST, NMT_START
from rig.drivers.profiles.rig_nodes.protocol import SW_FAULT, SW_OPERATION_ENABLED
from rig import runner
from rig.config.load import load_config
from rig.analysis.summary import format_summary
from rig.sim_device.runner import DeviceRunner, device_filters
from tests.helpers import config_dir_copy

pytestmark = pytest.mark.socketcan

ROOT = Path(__file__).resolve().parents[2]
IFACE = "vcan0"
# Start-ups (a fresh sim-device interpreter; a forked rig up to its first SYNC) are bounded by the
# CPU time the starting process uses, not by wall time: on a loaded guest a start-up takes longer on
# the wall clock (other processes run meanwhile) but not in its own CPU seconds. Imports cost ~1.5 CPU
# s on the host, 17-50x that in the emulated guest. The wall-clock backstop only ends a start-up that
# hangs without using CPU.
START_CPU_S = 150.0
START_BACKSTOP_S = 1800.0
RUN_TIMEOUT = 300.0     # s for a rig run to end (lockstep in the guest: ≈ 8 ms per tick)
RECV_TIMEOUT = 20.0
# Timeouts that fit the slow guest (the lab values are 20 ms / 2 s); they change no figure.
GUEST_EDITS = {"control": {"loop": {"startup_timeout": 60.0, "lockstep_timeout": 30.0}}}


# ------------------------------------------------------------------------- processes


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` (Linux /proc), s."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_started(done, pid: int, alive, what: str) -> None:
    """Wait until ``done(slice_s)`` is true while the process ``pid`` starts; fail when it died,
    used more than START_CPU_S of CPU, or hung (no progress) for START_BACKSTOP_S."""
    backstop = time.monotonic() + START_BACKSTOP_S
    while not done(1.0):
        assert alive(), f"{what}: the process ended during its start-up"
        cpu = cpu_seconds(pid)
        assert cpu <= START_CPU_S, f"{what}: not started after {cpu:.0f} s of its own CPU time"
        assert time.monotonic() < backstop, f"{what}: no start within {START_BACKSTOP_S:g} s (hung?)"


class SimDeviceProcess:
    """`sim-device` in its own interpreter; its output is collected by reader threads."""

    def __init__(self, iface: str, clock: str, config: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.sim_device.cli", "--iface", iface, "--clock", clock, "--config", str(config)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._serving = threading.Event()
        self._readers = [threading.Thread(target=self._read, args=(s,), daemon=True)
                         for s in (self.proc.stdout, self.proc.stderr)]
        for r in self._readers:
            r.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))
            if "serving on" in line:
                self._serving.set()
        if self.proc.poll() is not None:
            self._serving.set()     # it ended: wake the waiter, which reports the output

    def wait_serving(self) -> None:
        wait_started(self._serving.wait, self.proc.pid, lambda: self.proc.poll() is None,
                     f"sim-device did not start serving: {self.output}")
        assert self.proc.poll() is None, f"sim-device did not start serving: {self.output}"

    def stop(self) -> int:
        """SIGTERM (a clean stop), then its exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.wait_exit()

    def wait_exit(self, timeout: float = RUN_TIMEOUT) -> int:
        code = self.proc.wait(timeout=timeout)
        for r in self._readers:
            r.join(timeout=RECV_TIMEOUT)
        return code

    @property
    def output(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture
def sim_device() -> Iterator:
    procs: list[SimDeviceProcess] = []

    def start(iface: str, clock: str, config: Path) -> SimDeviceProcess:
        p = SimDeviceProcess(iface, clock, config)
        procs.append(p)
        p.wait_serving()
        return p

    yield start
    for p in procs:
        if p.proc.poll() is None:
            p.proc.kill()
            p.proc.wait()


def _rig_child(argv: list[str], out: str, err: str) -> None:
    fd_out = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    fd_err = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(fd_out, 1)
    os.dup2(fd_err, 2)
    sys.stdout = open(1, "w", encoding="utf-8", closefd=False)
    sys.stderr = open(2, "w", encoding="utf-8", closefd=False)
    from rig.cli import main
    code = main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)


# What `rig run` imports lazily (the command modules, both profiles, scipy's filter designs, the
# session and real-time set-up): imported in the test process before it forks a rig, so the child
# starts with nothing to import -- a load-independent start (in the loaded emulated guest these
# imports took minutes and made the first-frame waits race the start-up).
PREIMPORT = ("rig.cli", "rig.commands.run", "rig.commands.common", "rig.startup", "rig.control.realtime", "rig.session",
             "rig.session.live", "rig.analysis.margins", "rig.drivers.profiles.rig_nodes.profile",
             "rig.drivers.profiles.cia402.profile", "rig.drivers.profiles.cia402.canopen_setup", "scipy.signal", "scipy.linalg",
             "can.interfaces.socketcan")


class ForkedRig:
    """`rig ARGV` in a forked child process; stdout/stderr go to files."""

    def __init__(self, argv: list[str], tmp: Path) -> None:
        for name in PREIMPORT:
            importlib.import_module(name)
        self.out, self.err = tmp / "rig.stdout", tmp / "rig.stderr"
        self.proc = mp.get_context("fork").Process(target=_rig_child, args=(argv, str(self.out), str(self.err)))
        self.proc.start()

    def wait(self, timeout: float = RUN_TIMEOUT) -> int:
        self.proc.join(timeout)
        if self.proc.exitcode is None:
            self.proc.kill()
            self.proc.join()
            pytest.fail(f"rig did not finish within {timeout} s:\n{self.stdout}\n{self.stderr}")
        return self.proc.exitcode

    def recv_first(self, bus: can.BusABC) -> can.Message:
        """The first frame of the rig on ``bus``, waited for as its start-up (:func:`wait_started`)."""
        got: list[can.Message] = []

        def done(slice_s: float) -> bool:
            msg = bus.recv(slice_s)
            if msg is not None:
                got.append(msg)
            return bool(got)

        wait_started(done, self.proc.pid, self.proc.is_alive,
                     f"rig sent nothing: {self.stdout}{self.stderr}")
        return got[0]

    def recv_alive(self, bus: can.BusABC, what: str, device: "ForkedSimDevice",
                   timeout: float = RECV_TIMEOUT) -> can.Message:
        """The next frame on ``bus`` while the rig lives (``what`` is waited for): a rig that stopped
        by itself fails at once with its own and the device's output, not after the timeout."""
        end = time.monotonic() + timeout
        while True:
            msg = bus.recv(0.5)
            if msg is not None:
                return msg
            alive = self.proc.is_alive()
            if not alive or time.monotonic() > end:
                state = f"nothing within {timeout:g} s, rig alive" if alive else f"rig exited {self.proc.exitcode}"
                pytest.fail(f"waiting for {what}: {state}; rig: {self.stdout}{self.stderr}; device: {device.output}")

    @property
    def stdout(self) -> str:
        return self.out.read_text(encoding="utf-8") if self.out.exists() else ""

    @property
    def stderr(self) -> str:
        return self.err.read_text(encoding="utf-8") if self.err.exists() else ""


@pytest.fixture
def forked_device() -> Iterator:
    """start(argv) -> a running :class:`ForkedSimDevice`; killed at the end if still alive."""
    devs: list[ForkedSimDevice] = []

    def start(argv: list[str]) -> "ForkedSimDevice":
        devs.append(ForkedSimDevice(argv))
        return devs[-1]

    yield start
    for d in devs:
        d.kill()


def _device_child(argv: list[str], out_fd: int) -> None:
    os.dup2(out_fd, 1)
    os.dup2(out_fd, 2)
    os.close(out_fd)
    sys.stdout = open(1, "w", encoding="utf-8", closefd=False, buffering=1)
    sys.stderr = open(2, "w", encoding="utf-8", closefd=False, buffering=1)
    # imported here, not before the fork: the module installs sim-device's start-up signal handlers
    from rig.sim_device.cli import main
    code = main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)


# What `sim-device` imports: done in the test process before it forks a device (rig.sim_device.cli
# itself only in the child, see _device_child).
DEVICE_PREIMPORT = ("rig.sim_device.runner", "rig.sim_device.profiles.rig_nodes", "rig.sim_device.profiles.cia402",
                    "rig.drivers.profiles.rig_nodes.profile", "rig.drivers.profiles.cia402.profile", "can.interfaces.socketcan")


class ForkedSimDevice:
    """`sim-device ARGV` (its own entry point, rig.sim_device.cli.main) in a process forked from the
    test process, which has imported its modules already; output is collected by a reader thread.

    For the SIGKILL tests, run many times in a row under load: a fresh interpreter's imports cost
    minutes of the loaded emulated guest per start (the lockstep comparisons keep the fresh
    `python -m rig.sim_device.cli` of :class:`SimDeviceProcess`)."""

    def __init__(self, argv: list[str]) -> None:
        for name in DEVICE_PREIMPORT:
            importlib.import_module(name)
        r, w = os.pipe()
        self.proc = mp.get_context("fork").Process(target=_device_child, args=(argv, w))
        self.proc.start()
        os.close(w)
        self.lines: list[str] = []
        self._serving = threading.Event()
        self._reader = threading.Thread(target=self._read, args=(os.fdopen(r, encoding="utf-8"),), daemon=True)
        self._reader.start()
        wait_started(self._serving.wait, self.proc.pid, self.proc.is_alive,
                     f"sim-device did not start serving: {self.output}")
        assert self.proc.is_alive(), f"sim-device did not start serving: {self.output}"

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))
            if "serving on" in line:
                self._serving.set()
        self._serving.set()     # it ended: wake the waiter, which reports the output

    def stop(self) -> int:
        """SIGTERM (a clean stop), then its exit status."""
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(RUN_TIMEOUT)
        self._reader.join(RECV_TIMEOUT)
        return self.proc.exitcode

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join()

    @property
    def output(self) -> str:
        return "\n".join(self.lines)


def _ids(cfg, *names: str) -> list[dict]:
    return [{"can_id": cfg.layout.codecs[n].cob_id, "can_mask": 0x7FF, "extended": False} for n in names]


def _sync(lay, bus: can.BusABC, counter: int) -> int:
    """A SYNC carrying ``counter``, as a master sends it; returns the counter."""
    bus.send(can.Message(arbitration_id=lay.sync.cob_id, is_extended_id=False, data=[counter]))
    return counter


def _recv(bus: can.BusABC, timeout: float = RECV_TIMEOUT) -> can.Message:
    msg = bus.recv(timeout)
    assert msg is not None, f"nothing received within {timeout} s"
    return msg


def _summary_lines(text: str) -> dict[str, str]:
    keys = ("tracking error vs encoder", "tracking error vs true", "steady state:", "missed deadlines")
    return {k: line.strip() for line in text.splitlines() for k in keys if line.strip().startswith(k)}


# ---------------------------------------------------------------------------- tests


def test_encoder_amplifier_round_trip_over_vcan_with_kernel_filters() -> None:
    """Rig-side drivers and the simulated nodes on two SocketCAN sockets, each with its kernel filters."""
    cfg = load_config()
    lay = cfg.layout
    rig_bus = open_bus(IFACE, can_filters=runner.rig_filters(cfg))
    dev_bus = open_bus(IFACE, can_filters=device_filters(lay))
    other = open_bus(IFACE)
    device = DeviceRunner(dev_bus, lay, cfg.plant, cfg.sim, "sim", cfg.control.loop.period)
    try:
        assert rig_bus._is_filtered and dev_bus._is_filtered, "python-can fell back to software filters"
        device.start()
        boot = [_recv(rig_bus) for _ in range(2)]           # boot-up of both nodes
        assert sorted(m.arbitration_id for m in boot) == sorted(lay.ids("encoder_heartbeat",
                                                                        "amplifier_heartbeat"))
        assert all(m.data[0] == 0x00 for m in boot)
        master, amp, enc = Master(lay, rig_bus), AmplifierDriver(lay, rig_bus), EncoderDriver(lay)
        master.nmt(NMT_START, 0)
        amp.enable(2.5)
        counter = _sync(lay, rig_bus, 1)
        got = {}
        while len(got) < 3:
            m = _recv(rig_bus)
            got.setdefault(m.arbitration_id, m)
        r = enc.handle_position(got[lay.encoder_position.cob_id].data, 0.0)
        assert r.sync_counter == counter and r.valid and r.counts == 0
        st = lay.amplifier_status.decode(got[lay.amplifier_status.cob_id].data)
        assert st["statusword"] & SW_OPERATION_ENABLED and st["voltage"] == pytest.approx(2.5)
        assert lay.sim_truth.cob_id in got
        # the next SYNC sees the plant moved one period under 2.5 V
        counter = _sync(lay, rig_bus, 2)
        m = _recv(rig_bus)
        assert m.arbitration_id == lay.encoder_position.cob_id
        theta_true = None
        while theta_true is None:
            t = _recv(rig_bus)
            if t.arbitration_id == lay.sim_truth.cob_id:
                theta_true = lay.sim_truth.unpack(t.data)[0]
        assert enc.handle_position(m.data, 0.0).sync_counter == counter and theta_true > 0
        # kernel filters: a foreign id and the rig's own SYNC never reach the rig's socket;
        # the sentinel (an id the rig accepts) is queued behind anything that would have
        other.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
        other.send(can.Message(arbitration_id=lay.sync.cob_id, is_extended_id=False, data=b"\x05"))
        other.send(can.Message(arbitration_id=lay.encoder_heartbeat.cob_id, is_extended_id=False, data=b"\x7e"))
        wanted = set(lay.ids("encoder_position", "encoder_emcy", "encoder_heartbeat", "amplifier_status",
                             "amplifier_emcy", "amplifier_heartbeat", "sim_truth"))
        while True:
            m = _recv(rig_bus)
            assert m.arbitration_id in wanted, f"frame 0x{m.arbitration_id:03X} passed the rig's filters"
            if m.arbitration_id == lay.encoder_heartbeat.cob_id and m.data[0] == 0x7E:
                break
    finally:
        device.stop()
        for b in (rig_bus, dev_bus, other):
            b.shutdown()


def test_two_process_lockstep_matches_embedded(tmp_path, sim_device) -> None:
    """`sim-device --clock sim` and `rig run --clock sim` as processes over vcan0: the same figures,
    to every printed digit, as the embedded lockstep run."""
    config = config_dir_copy(tmp_path, **GUEST_EDITS)
    cfg = load_config(config).replace(loop={"clock": "sim", "duration": 3.0}, sensing={"scheme": "foh"})
    embedded = format_summary(runner.run(cfg), cfg)

    dev = sim_device(IFACE, "sim", config)
    proc = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--iface", IFACE, "--clock", "sim",
                           "--duration", "3", "--sensing", "foh", "--config", str(config), "--quiet"],
                          cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    print(f"two-process:\n{proc.stdout}\nembedded:\n{embedded}")
    assert "3000 ticks (3.000 s of 3.000 s)" in proc.stdout and "completed" in proc.stdout
    two, one = _summary_lines(proc.stdout), _summary_lines(embedded)
    assert len(one) == 4 and "peak-to-peak" in one["tracking error vs encoder"]
    assert two == one, f"two-process:\n{proc.stdout}\nembedded:\n{embedded}"
    assert "frames lost 0 (stale 0) | malformed 0 | unknown 0" in proc.stdout
    assert dev.stop() == 0, dev.output


RT_PERIOD = 0.01   # s: a real-time period the emulated guest can roughly keep (see _realtime_config)


def _realtime_config(tmp_path: Path, master_timeout_ms: float, safety: dict | None = None,
                     loop_edits: dict | None = None) -> Path:
    """Real clock in the emulated guest, which shares two host cores with everything else.

    A SYNC→encoder-answer round trip there takes ≈ 2–8 ms (native: tens of µs), so at 1 kHz no
    answer makes its window, and even at T = 10 ms the control delay swings with the host's load
    — enough to destabilise the LQR loop designed for a prompt sample. So the guest's real-time
    runs use T = 10 ms and the feed-forward path alone (a command that does not depend on when
    samples arrive: the run's outcome cannot depend on the host's load), tolerate lost samples,
    and give the amplifier's master watchdog a timeout the slow guest can keep. What they check is
    the cross-process real-time machinery; the 1 kHz closed loop runs on a native kernel (docs/testing.md).
    """
    loop = {"period": RT_PERIOD, "encoder_timeout": 0.8 * RT_PERIOD, "startup_timeout": 60.0,
            "max_missed_in_row": 50, **(loop_edits or {})}
    # (no bring-up direction check: a real-time doublet in the slow guest proves nothing of this
    # machinery; tests/socketcan/test_polarity_vcan.py runs the check over vcan0 in lockstep)
    return config_dir_copy(tmp_path, control={"loop": loop, "controller": {"feedback": False},
                                              "sensing": {"filter_cutoff_hz": 0.2 / RT_PERIOD},
                                              "safety": {"angle_limit": 3.0, **(safety or {})},
                                              "direction_check": {"enabled": False}},
                           sim={"master_timeout_ms": master_timeout_ms})


def test_two_process_realtime_run_completes_with_timing(tmp_path, sim_device) -> None:
    config = _realtime_config(tmp_path, master_timeout_ms=2000.0)
    dev = sim_device(IFACE, "real", config)
    rig = ForkedRig(["run", "--iface", IFACE, "--clock", "real", "--duration", "3", "--config", str(config),
                     "--quiet"], tmp_path)
    assert rig.wait() == 0, rig.stdout + rig.stderr
    out = rig.stdout
    print(out)           # the guest's figures, in the junit xml with -o junit_logging=system-out
    assert "clock real, 300 ticks (3.000 s of 3.000 s)" in out and "completed" in out, out
    assert re.search(r"timing: period jitter p50 [0-9.]+ µs, p99 [0-9.]+ µs, max [0-9.]+ µs \| "
                     r"SYNC→command p50 [0-9.]+ µs", out), out
    lost = int(re.search(r"frames lost (\d+) \(stale \d+\)", out).group(1))
    assert lost < 300, "no encoder answer arrived in time"
    assert "tracking error vs true θ" in out, out      # sim_truth frames matched to answered ticks
    assert dev.stop() == 0, dev.output


# The run before a kill only has to drive the amplifier and send SYNC until it dies. A drive status
# carries no SYNC counter, so the rig credits it to the tick of its latest SYNC: when the loaded
# guest's device answers one tick late for 11 ticks in a row, the applied-vs-commanded row (10
# ticks, the previous tick's command against this one's) stops the run before the kill, and the
# test then waited for frames that no longer came. Those rows have their own tests
# (tests/test_drive_safety.py); the kill tests run without them.
# The same for the encoder-loss row (max_missed_in_row, tested by test_fault_rows.py's
# test_encoder_silent_stops_safely_after_max_missed_in_row): feed-forward alone needs no sample, and
# 50 answers in a row that miss their 8 ms window are what a starved emulated guest can give.
KILL_SAFETY = {"applied_mismatch_ticks": 10_000, "drive_silent_ticks": 10_000}
KILL_LOOP = {"max_missed_in_row": 1_000_000}


def test_sigkill_of_the_rig_drops_the_amplifier_to_zero(tmp_path, forked_device) -> None:
    """Heartbeat/SYNC watchdog across processes: SIGKILL the rig mid-run; after master_timeout the
    sim-device's amplifier faults (EMCY 0x8130) and applies 0 V."""
    timeout_ms = 500.0
    config = _realtime_config(tmp_path, master_timeout_ms=timeout_ms, safety=KILL_SAFETY, loop_edits=KILL_LOOP)
    cfg = load_config(config)
    lay = cfg.layout
    dev = forked_device(["--iface", IFACE, "--clock", "real", "--config", str(config)])
    mon = open_bus(IFACE, can_filters=_ids(cfg, "sync", "amplifier_status", "amplifier_emcy"))
    # --no-log: this test is about the watchdog. With logging, the rig's start-up also started the
    # session writer (a fresh interpreter importing numpy: tens of seconds in the emulated guest)
    # and ran git twice for the session's version record, all before its first SYNC, so the wait
    # below for the first frame (RECV_TIMEOUT) could run out — and the session went into the
    # checkout (the child's cwd), not tmp_path.
    rig = ForkedRig(["run", "--iface", IFACE, "--clock", "real", "--duration", "600", "--config", str(config),
                     "--quiet", "--no-log"], tmp_path)
    try:
        # wait until the amplifier reports it drives a non-zero voltage
        last_sync = None
        first = True
        while True:
            # the first frame waits out the forked rig's start-up (its imports run in the child,
            # slow in the emulated guest): the same bound as a fresh sim-device's start
            # a stop before the kill (the rig's own reason, or the device's watchdog) says which, at once
            m = rig.recv_first(mon) if first else rig.recv_alive(mon, "the drive's voltage before the kill", dev)
            first = False
            if m.arbitration_id == lay.sync.cob_id:
                last_sync = m.timestamp
            elif m.arbitration_id == lay.amplifier_emcy.cob_id:
                pytest.fail(f"the amplifier sent EMCY 0x{lay.amplifier_emcy.unpack(m.data)[0]:04X} before the kill; "
                            f"rig alive: {rig.proc.is_alive()}; rig: {rig.stdout}{rig.stderr}; device: {dev.output}")
            elif m.arbitration_id == lay.amplifier_status.cob_id:
                s = lay.amplifier_status.decode(m.data)
                if s["statusword"] & SW_OPERATION_ENABLED and abs(s["voltage"]) > 0.01:
                    break
        rig.proc.kill()                          # SIGKILL: no clean stop, no disable, no NMT stop
        rig.proc.join(RECV_TIMEOUT)
        assert rig.proc.exitcode == -signal.SIGKILL
        while True:
            m = _recv(mon, timeout=RECV_TIMEOUT + timeout_ms / 1000)
            if m.arbitration_id == lay.sync.cob_id:
                last_sync = m.timestamp
            elif m.arbitration_id == lay.amplifier_emcy.cob_id:
                code = lay.amplifier_emcy.unpack(m.data)[0]
                assert code == EMCY_MASTER_LOST, f"EMCY 0x{code:04X}"
                break
        assert last_sync is not None
        assert m.timestamp - last_sync >= timeout_ms / 1000    # kernel receive timestamps
        # ask the amplifier itself: a SYNC from the test, as a master would send
        _sync(lay, mon, 1)
        while True:
            m = _recv(mon)
            if m.arbitration_id == lay.amplifier_status.cob_id:
                break
        s = lay.amplifier_status.decode(m.data)
        assert s["statusword"] & SW_FAULT and not s["statusword"] & SW_OPERATION_ENABLED
        assert s["voltage"] == 0.0
    finally:
        if rig.proc.is_alive():
            rig.proc.kill()
        mon.shutdown()
    assert dev.stop() == 0, dev.output


@pytest.fixture
def private_vcan() -> Iterator[str]:
    """A vcan of this test alone, so taking it down never disturbs vcan0 (needs root: the VM is)."""
    if os.geteuid() != 0:
        pytest.skip("needs root to create a vcan interface")
    name = f"vcanrig{os.getpid() % 10000}"
    subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], check=True)
    subprocess.run(["ip", "link", "set", name, "up"], check=True)
    yield name
    subprocess.run(["ip", "link", "delete", name], check=False)


def _rig_has_out_option() -> bool:
    """Whether `rig run` takes --out (MCAP session logging, a separate issue) yet."""
    import argparse

    from rig.cli import build_parser
    sub = next(a for a in build_parser(["run"])._actions if isinstance(a, argparse._SubParsersAction))
    return "--out" in sub.choices["run"].format_help()


def test_link_down_mid_run_is_a_clean_stop(tmp_path, sim_device, private_vcan) -> None:
    """`ip link set IF down` during a run: the rig stops cleanly with the reason and exit 1 (and, once
    `rig run --out` exists, leaves a valid session file); the sim-device ends with the reason too."""
    config = config_dir_copy(tmp_path, **GUEST_EDITS)
    cfg = load_config(config)
    dev = sim_device(private_vcan, "sim", config)
    mon = open_bus(private_vcan, can_filters=_ids(cfg, "sync"))
    # the direction check off: the link goes down after 200 SYNCs of the loop itself, not of the check
    argv = ["run", "--iface", private_vcan, "--clock", "sim", "--duration", "600", "--config", str(config),
            "--quiet", "--set", "direction_check.enabled=false"]
    session = tmp_path / "session.mcap"
    with_session = _rig_has_out_option()
    if with_session:
        argv += ["--out", str(session)]
    rig = ForkedRig(argv, tmp_path)
    try:
        for i in range(200):                       # the run is under way: 200 SYNCs seen
            # the first waits out the forked rig's start-up, session writer included (see above)
            assert (rig.recv_first(mon) if i == 0 else _recv(mon)).arbitration_id == cfg.layout.sync.cob_id
        subprocess.run(["ip", "link", "set", private_vcan, "down"], check=True)
        code = rig.wait()
    finally:
        mon.shutdown()
    out, err = rig.stdout, rig.stderr
    assert code == 1, out + err
    assert "Traceback" not in out + err, err
    first = out.splitlines()[0]
    assert first.startswith("rig run: sensing foh, clock sim, ") and "Network is down" in first, out
    ticks = int(re.search(r"clock sim, (\d+) ticks", first).group(1))
    assert 200 <= ticks < 600_000
    assert dev.wait_exit() == 1               # it stops by itself, on the same error
    assert "sim-device: CAN bus error:" in dev.output and "Network is down" in dev.output, dev.output
    if with_session:
        _check_session_file(session, ticks)


def _check_session_file(path: Path, ticks: int) -> None:
    """A session written up to a bus failure must be a complete, readable MCAP file."""
    from mcap.reader import make_reader
    files = [path] if path.is_file() else sorted(path.glob("**/*.mcap")) if path.is_dir() else []
    assert files, f"no session file at {path}"
    with open(files[0], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None, "MCAP file has no summary"
        assert summary.statistics.message_count > ticks
        n = sum(1 for _ in reader.iter_messages())
    assert n == summary.statistics.message_count


def test_kernel_error_frames_reach_the_rig_decoded_and_bus_off_stops_it(tmp_path, sim_device) -> None:
    """Error frames on the wire (sent with CAN_ERR_FLAG, as a controller driver would report them; vcan
    itself never generates any) pass the rig's id filters, are counted by kind, and bus-off stops the
    run with the reason; the summary shows them."""
    config = config_dir_copy(tmp_path, **GUEST_EDITS)
    cfg = load_config(config)
    dev = sim_device(IFACE, "sim", config)
    mon = open_bus(IFACE, can_filters=_ids(cfg, "sync"))
    # --no-log: the session writer's own interpreter start-up must not eat the 20 s the first SYNC may take
    rig = ForkedRig(["run", "--iface", IFACE, "--clock", "sim", "--duration", "600", "--config", str(config),
                     "--quiet", "--no-log"], tmp_path)
    try:
        for i in range(100):       # the first SYNC waits out the forked rig's start-up (see above)
            assert (rig.recv_first(mon) if i == 0 else _recv(mon)).arbitration_id == cfg.layout.sync.cob_id
        for cls, d1 in ((0x004, 0x10), (0x004 | 0x200, 0x20), (0x040, 0x00)):   # RX passive, TX passive, bus-off
            data = bytes([0, d1, 0, 0, 0, 0, 130, 7])
            mon.send(can.Message(arbitration_id=cls, is_extended_id=False, is_error_frame=True, data=data))
        code = rig.wait()
    finally:
        mon.shutdown()
    out = rig.stdout
    assert code == 1, out + rig.stderr
    assert out.splitlines()[0].endswith("— CAN controller error: bus-off"), out
    assert "CAN error frames 3: error-passive 2, counters 1, bus-off 1" in out, out
    assert "  last: bus-off" in out, out
    assert dev.stop() == 0, dev.output


def test_kernel_sync_paces_the_loop_from_the_broadcast_manager(tmp_path, sim_device) -> None:
    """loop.sync_source: kernel — SocketCAN's BCM sends the 1..240 SYNC sequence, the rig paces
    itself on the SYNCs it receives and reports their period as seen on the bus."""
    period = 0.05        # the emulated guest needs ~10 ms per tick; the BCM does not wait for it
    config = config_dir_copy(tmp_path, control={
        "loop": {"period": period, "encoder_timeout": 0.8 * period, "startup_timeout": 60.0,
                 "max_missed_in_row": 50, "sync_source": "kernel"},
        "controller": {"feedback": False},
        "sensing": {"filter_cutoff_hz": 0.2 / period, "velocity_cutoff_hz": 0.2 / period},
        "safety": {"angle_limit": 3.0}, "direction_check": {"enabled": False}},   # (about SYNC pacing)
        sim={"master_timeout_ms": 2000.0})
    dev = sim_device(IFACE, "real", config)
    mon = open_bus(IFACE, can_filters=_ids(load_config(config), "sync"))
    # --no-log: the test is about SYNC pacing; the session writer's start-up (a fresh interpreter in
    # the emulated guest) only adds a load-dependent wait before the first SYNC
    rig = ForkedRig(["run", "--iface", IFACE, "--clock", "real", "--duration", "3", "--config", str(config),
                     "--quiet", "--no-log"], tmp_path)
    try:
        assert rig.wait() == 0, rig.stdout + rig.stderr
        out = rig.stdout
        print(out)
        assert "clock real, 60 ticks (3.000 s of 3.000 s)" in out and "completed" in out, out
        assert_kernel_sync_as_monitored(out, list(iter(lambda: mon.recv(0.0), None)))
    finally:
        mon.shutdown()
    assert dev.stop() == 0, dev.output


def test_kernel_sync_is_refused_on_a_non_socketcan_bus_and_in_lockstep(tmp_path) -> None:
    config = config_dir_copy(tmp_path, control={"loop": {"sync_source": "kernel"}})
    r = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--iface", "virtual:x", "--clock", "real",
                        "--duration", "1", "--config", str(config), "--no-log"], capture_output=True, text=True)
    assert r.returncode == 1 and "needs a SocketCAN interface" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--clock", "sim", "--duration", "1",
                        "--config", str(config), "--no-log"], capture_output=True, text=True)
    assert r.returncode == 2 and "sync_source" in r.stderr, r.stderr


def assert_kernel_sync_as_monitored(out: str, syncs: list[can.Message]) -> None:
    """The rig's summary reports the kernel SYNC period the bus carried, and the SYNCs were its ticks.

    The figure is the bus's: the same BCM frames as a monitor sees them (kernel receive stamps).
    Against T itself no bound holds on an emulated guest of a loaded host (57-63 ms seen for 50)."""
    m = re.search(r"kernel SYNC on the bus \(receive timestamps\): period ([0-9.]+) µs mean", out)
    assert m, out
    seen = (syncs[-1].timestamp - syncs[0].timestamp) / (len(syncs) - 1) * 1e6
    assert abs(float(m.group(1)) - seen) < 0.02 * seen, (seen, out)
    assert "unknown 0 " in out, out          # the SYNCs it received were ticks, not strays
    counters = [msg.data[0] for msg in syncs]
    # the BCM's counter sequence, as CANopen's SYNC counter runs: each next one is +1 (mod 240)
    assert len(counters) >= 59
    assert all(b == a % 240 + 1 for a, b in zip(counters, counters[1:])), counters[:20]
