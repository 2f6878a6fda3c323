"""Test helpers for the fault rows: a lockstep loop on a closed in-process wire, a recording sink, bus wrappers."""
from __future__ import annotations

import dataclasses
import os
import threading
import time
from typing import Any, Callable

import can

from rig.drivers.canopen_ids import NMT_STOP
from rig.drivers.profiles.rig_nodes.protocol import CW_SHUTDOWN
from rig import runner
from rig.config.load import RigConfig, load_config
from rig.control.loop import ControlLoop, RunResult
from rig.runner import rig_filters
from rig.sim_device.faults import FaultConfig
from rig.config_io.strict_yaml import revalidate
from rig.drivers.inproc import InProcessBus, InProcessWire
from rig.sim_device.runner import DeviceRunner, InlineDevice, device_filters


def with_faults(cfg: RigConfig, **faults: Any) -> RigConfig:
    """cfg with sim.yaml's faults section replaced (validated as the file would be)."""
    fc = revalidate(FaultConfig(), "sim.yaml", "faults", **faults)
    return dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, faults=fc))


def direct_bus(cfg: RigConfig, filters: bool = True) -> InProcessBus:
    """The embedded lockstep set-up (inline device on a closed wire); ``.device`` is the device."""
    wire = InProcessWire("fault-test", closed=True)
    bus = wire.bus(can_filters=rig_filters(cfg) if filters else None)
    bus.device = InlineDevice(wire, cfg.layout, cfg.plant, cfg.sim, cfg.control.loop.clock,
                              cfg.control.loop.period).device
    return bus


class RecordingSink:
    """Keeps what the loop shows a session sink: frames (copied), ticks, events."""

    def __init__(self, on_tick: Callable[[int], None] | None = None) -> None:
        self.tx: list[can.Message] = []
        self.rx: list[can.Message] = []
        self.ticks = 0
        self.events: list[tuple[float, str, dict]] = []
        self.on_tick = on_tick
        self.closed = False

    def frame(self, msg: can.Message, tx: bool) -> None:
        copy = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           data=bytes(msg.data), timestamp=msg.timestamp)
        (self.tx if tx else self.rx).append(copy)

    def tick(self, k: int) -> None:
        self.ticks += 1
        if self.on_tick is not None:
            self.on_tick(k)

    def event(self, t: float, kind: str, **data: Any) -> None:
        self.events.append((t, kind, data))

    def close(self) -> None:
        self.closed = True

    def kinds(self, kind: str) -> list[dict]:
        return [d for _, k, d in self.events if k == kind]


def assert_stopped_safely(cfg: RigConfig, sink: RecordingSink, result: RunResult) -> None:
    """The stop sequence went out: amplifier shutdown at 0 V, then NMT stop to all nodes."""
    lay = cfg.layout
    cmd_id, nmt_id = lay.amplifier_command.cob_id, lay.nmt.cob_id
    after = [m for m in sink.tx if m.arbitration_id in (cmd_id, nmt_id)][-2:]
    assert [m.arbitration_id for m in after] == [cmd_id, nmt_id], after
    cw, v = lay.amplifier_command.unpack(after[0].data)
    assert cw == CW_SHUTDOWN and v == 0
    assert tuple(after[1].data) == (NMT_STOP, 0)
    assert result.shutdown_ok and "amplifier disabled" in result.shutdown and "NMT stop sent" in result.shutdown


def run_loop(cfg: RigConfig, bus: can.BusABC, sink: RecordingSink | None = None) -> tuple[RunResult, RecordingSink]:
    sink = sink or RecordingSink()
    try:
        result = ControlLoop(cfg, bus, sink).run()
    finally:
        bus.shutdown()
    return result, sink


class WrappedBus(can.BusABC):
    """A python-can bus around another one, for failures the device cannot produce itself."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        self.sent = 0
        self.received = 0
        self.channel_info = f"wrapped {inner.channel_info}"
        super().__init__(channel="wrapped")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), True

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.inner.recv(timeout)
        if msg is not None:
            self.received += 1
        return msg

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


class FailingBus(WrappedBus):
    """send raises (ENOBUFS-style) from send number ``fail_send_at`` on, or recv after N frames."""

    def __init__(self, inner: can.BusABC, fail_send_at: int | None = None, fail_recv_after: int | None = None,
                 send_error: Exception | None = None, recv_error: Exception | None = None,
                 failures: int | None = None) -> None:
        super().__init__(inner)
        self.fail_send_at, self.fail_recv_after = fail_send_at, fail_recv_after
        self.send_error, self.recv_error = send_error, recv_error
        self.failures = failures          # None: fail for ever once started; n: only n times
        self.failed = 0

    def _failing(self) -> bool:
        return self.failures is None or self.failed < self.failures

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_send_at is not None and self.sent + 1 >= self.fail_send_at and self._failing():
            self.sent += 1
            self.failed += 1
            raise self.send_error
        super().send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.fail_recv_after is not None and self.received >= self.fail_recv_after and self._failing():
            self.failed += 1
            raise self.recv_error
        return super().recv(timeout)


class InjectingBus(WrappedBus):
    """Hands the loop extra frames (unknown, malformed, error frames) every ``every`` received frames."""

    def __init__(self, inner: can.BusABC, frames: list[can.Message], every: int = 50) -> None:
        super().__init__(inner)
        self.frames, self.every = frames, every
        self.injected = 0
        self._n = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self._n += 1
        if self._n % self.every == 0 and self.frames:
            msg = self.frames[self.injected % len(self.frames)]
            self.injected += 1
            return msg
        return super().recv(timeout)


class StallingBus(WrappedBus):
    """send blocks for ``stall_s`` at send number ``at`` (a stuck TX queue; real clock)."""

    def __init__(self, inner: can.BusABC, at: int, stall_s: float) -> None:
        super().__init__(inner)
        self.at, self.stall_s = at, stall_s

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.sent + 1 == self.at:
            end = time.perf_counter() + self.stall_s
            while time.perf_counter() < end:
                pass
        super().send(msg, timeout)


class KillableBus(WrappedBus):
    """After kill(), send and recv freeze (the process is gone: nothing more goes out) until
    release(), then raise, so the frozen loop thread can end."""

    def __init__(self, inner: can.BusABC) -> None:
        super().__init__(inner)
        self.killed = threading.Event()
        self.released = threading.Event()
        self.kill_time: float | None = None
        self._lock = threading.Lock()

    def kill(self) -> float:
        with self._lock:          # never between the check and the send of a frame
            self.kill_time = time.perf_counter()
            self.killed.set()
        return self.kill_time

    def _frozen(self) -> None:
        self.released.wait(30.0)
        raise can.CanOperationError("rig process killed")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            if not self.killed.is_set():
                super().send(msg, timeout)
                return
        self._frozen()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.killed.is_set():
            self._frozen()
        return super().recv(timeout)


class RigDiedEarly(AssertionError):
    """The rig stopped by itself before the kill (e.g. a busy machine tripped the watchdog)."""


@dataclasses.dataclass
class KillOutcome:
    t_kill: float                 # perf_counter() of the kill
    t_last_master: float          # perf_counter() of the last SYNC/heartbeat the amplifier saw
    t_zero: float | None          # perf_counter() at which the amplifier drove 0 V
    t_emcy_rx: float | None       # perf_counter() at which a bus listener had the EMCY
    emcy_code: int | None
    applied: float                # the amplifier's output after it all, V
    ticks_before_kill: int

    @property
    def kill_to_zero(self) -> float | None:
        return None if self.t_zero is None else self.t_zero - self.t_kill


# What the kill test needs of the run before the kill is only that the rig drives the amplifier
# and sends SYNC: feed-forward alone (a command that does not depend on when samples arrive)
# and no encoder-loss stop. With the defaults (answer within 0.6 ms, 10 misses in a row stop
# the run) a loaded machine, which leaves the freshly started device thread waiting for a CPU
# for the first ~10 ms, stopped the run before the kill: an unrelated safety row, with tests of
# its own (test_encoder_silent_stops_safely_after_max_missed_in_row).
# The drive-status rows likewise: a status carries no SYNC counter, so it is credited to the tick of
# the latest SYNC sent; a device thread that lags one tick behind for 11 ticks on a loaded machine
# made the applied-vs-commanded row stop the run before the kill (seen 1 in 150 loaded runs:
# "it reports -1.590 V against -1.696 V commanded", the previous tick's command). Both rows have
# tests of their own (tests/test_drive_safety.py).
KILL_RUN_LOOP = {"clock": "real", "duration": 30.0, "max_missed_in_row": 1_000_000}
KILL_RUN_CONTROLLER = {"feedback": False}
KILL_RUN_SAFETY = {"applied_mismatch_ticks": 10_000, "drive_silent_ticks": 10_000}


def kill_rig_and_watch(timeout_ms: float | None = None, run_s: float = 0.1, extra_s: float = 0.0) -> KillOutcome:
    """Real clock, in-process: the sim device in its thread, the rig loop in another; ``extra_s``
    after ``run_s`` of control, the rig's bus freezes (as if its process were SIGKILLed: nothing
    more goes out). Returns what the amplifier did and when."""
    cfg = load_config().replace(loop=KILL_RUN_LOOP, controller=KILL_RUN_CONTROLLER, safety=KILL_RUN_SAFETY,
                                direction_check={"enabled": False})   # the kill lands in the loop
    if timeout_ms is not None:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, master_timeout_ms=timeout_ms))
    lay = cfg.layout
    channel = f"kill-{os.getpid()}-{time.perf_counter_ns()}"
    dev_bus = can.Bus(interface="virtual", channel=channel, can_filters=device_filters(lay))
    rig_bus = KillableBus(can.Bus(interface="virtual", channel=channel, can_filters=runner.rig_filters(cfg)))
    listener = can.Bus(interface="virtual", channel=channel,
                       can_filters=[{"can_id": lay.amplifier_emcy.cob_id, "can_mask": 0x7FF, "extended": False}])
    device = DeviceRunner(dev_bus, lay, cfg.plant, cfg.sim, "real", cfg.control.loop.period).start()
    loop = ControlLoop(cfg, rig_bus)
    thread = threading.Thread(target=loop.run, name="rig-loop", daemon=True)
    try:
        thread.start()
        deadline = time.perf_counter() + 10.0
        while loop.counters.ticks < run_s / cfg.control.loop.period and thread.is_alive():
            if time.perf_counter() > deadline:
                raise RigDiedEarly("the rig loop did not get going")
            time.sleep(0.005)
        time.sleep(extra_s)
        dev = device.device
        if not thread.is_alive() or dev.amp_fault or not dev.amp_enabled:
            raise RigDiedEarly(f"the rig stopped before the kill: {loop.events[-1:]}")
        ticks = loop.counters.ticks
        t_kill = rig_bus.kill()
        # a wait for the frame, returning when it comes: generous, so a loaded machine cannot miss it
        watchdog_ms = timeout_ms if timeout_ms is not None else cfg.layout.spec.amplifier_master_timeout_ms
        msg = listener.recv(watchdog_ms / 1e3 + 10.0)
        t_emcy = time.perf_counter() if msg is not None else None
        code = lay.amplifier_emcy.unpack(msg.data)[0] if msg is not None else None
        device.stop()              # before reading its state: no thread writes it any more
        t0 = device.t0
        lost = dev.master_lost_at
        return KillOutcome(t_kill=t_kill, t_last_master=t0 + (lost - dev.events[-1][2]["after_master_s"])
                           if lost is not None else t0 + dev.last_master,
                           t_zero=None if lost is None else t0 + lost, t_emcy_rx=t_emcy, emcy_code=code,
                           applied=dev.applied, ticks_before_kill=ticks)
    finally:
        rig_bus.released.set()
        thread.join(5.0)
        device.stop()
        for b in (rig_bus, dev_bus, listener):
            b.shutdown()
