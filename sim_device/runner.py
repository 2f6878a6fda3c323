"""Runs a SimDevice on a bus: in a background thread (embedded default) or a process's main loop."""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Callable

import can

from rig.drivers.inproc import InProcessWire
from rig.drivers.profiles.rig_nodes.protocol import CanLayout
from rig.config_io.rig_file import params_from
from rig.config_io.strict_yaml import load_dataclass, read_yaml
from rig.plant import PendulumParams

from rig.sim_device.device import ClockMode, SimConfig
from rig.sim_device.profiles import DEFAULT_DEVICE_PROFILE, load_device_profile


POLL_S = 0.001   # longest wait for a frame; the device's next timer (watchdog, delayed frame) may cut it


def load_sim_config(path: Path | str) -> SimConfig:
    return load_dataclass(SimConfig, read_yaml(path), str(path))


def load_params(path: Path | str, mode: str | None = None) -> PendulumParams:
    """rig.yaml's plant, resolved as the rig resolves it (Table 1 in place, or ``from:`` an
    identified plant.yaml of input ``mode``): the simulator's default physics."""
    return params_from(read_yaml(path), str(path), mode)


def wall_offset(tries: int = 50) -> float:
    """time.time() − perf_counter(), from the tightest of ``tries`` bracketed reads.

    One pair of reads is off by however long the thread was preempted between them (ms on a
    loaded or emulated machine), and every bus timestamp would then map that much early or late:
    the master watchdog, timed from the last frame's timestamp, fired 3 ms early in the VM.
    """
    best_width, best = float("inf"), 0.0
    perf, wall = time.perf_counter, time.time
    for _ in range(tries):
        a = perf()
        w = wall()
        b = perf()
        if b - a < best_width:
            best_width, best = b - a, w - 0.5 * (a + b)
    return best


class DeviceRunner:
    """Feeds received frames to the device with the device clock's notion of now."""

    def __init__(self, bus: can.BusABC, layout: CanLayout, params: PendulumParams, cfg: SimConfig,
                 clock: ClockMode, period: float,
                 on_event: Callable[[str, float, dict], None] | None = None,
                 profile: str = DEFAULT_DEVICE_PROFILE) -> None:
        self.bus = bus
        self.device = load_device_profile(profile).Device(layout, params, cfg, clock, period, bus.send, on_event)
        self.clock = clock
        self._t0 = time.perf_counter()
        self._wall_offset = wall_offset()              # bus timestamps (time.time() base) → device time
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    @property
    def t0(self) -> float:
        """perf_counter() at device time 0 (real clock)."""
        return self._t0

    def now(self) -> float:
        return time.perf_counter() - self._t0 if self.clock == "real" else self.device.t

    def frame_time(self, msg: can.Message, now: float) -> float:
        """Real clock: when the frame was on the bus (its receive timestamp), not when this thread
        got round to it — a real node samples on SYNC reception and times its watchdog from the
        last frame received. However late this thread handles it (a loaded machine starves it for
        tens of ms): a stamp between the device's start and now is this clock's. Lockstep, or a
        timestamp from another epoch (before the start, after now): ``now``.

        (A 50 ms bound on the stamp's age made a frame handled later than that count as received
        when handled: on a loaded machine the rig's last SYNC before a kill was then timed after
        the kill — tests/test_fault_rows.py's kill row failed 1 run in 20.)"""
        if self.clock != "real":
            return now
        t = msg.timestamp - self._wall_offset - self._t0
        return t if 0.0 <= t <= now else now

    def run(self) -> None:
        """Serve until stop(); a bus error ends the loop and is kept in ``error``."""
        dev, recv, now = self.device, self.bus.recv, self.now
        dev.boot(now())
        try:
            while not self._stop.is_set():
                wait = dev.next_timer(now())
                msg = recv(wait if wait < POLL_S else POLL_S)
                t = now()
                if msg is not None:
                    dev.handle(msg, self.frame_time(msg, t))
                dev.poll(t)
        except (can.CanError, OSError) as exc:
            self.error = exc

    def start(self) -> "DeviceRunner":
        self._thread = threading.Thread(target=self.run, name="sim-device", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class InlineDevice:
    """A SimDevice on an in-process wire's port: it runs in the sender's thread, in bus order.

    No thread hand-off and no GIL contention: lockstep runs as fast as the code goes and a
    real-time run is not disturbed by a simulator thread. The clock semantics are those of
    DeviceRunner (lockstep time per SYNC, or the wall time that really passed). In real time
    the timers that fell due since the last frame (watchdog, heartbeats) fire at their own due
    time before the frame is handled, as DeviceRunner's thread would have fired them: the
    master watchdog trips between two SYNCs further apart than its timeout.
    """

    def __init__(self, wire: InProcessWire, layout, params: PendulumParams, cfg: SimConfig,
                 clock: ClockMode, period: float, profile: str = DEFAULT_DEVICE_PROFILE) -> None:
        self.clock = clock
        self._t0 = time.perf_counter()
        prof = load_device_profile(profile)
        handler = self._on_frame if clock == "real" else self._on_frame_lockstep
        send = wire.attach(handler, prof.device_filters(layout))
        self.device = prof.Device(layout, params, cfg, clock, period, send)
        burst = getattr(self.device, "send_answers_with", None)
        if burst is not None:
            burst(wire.deliver_many)                  # a SYNC's answers reach the wire in one call
        direct = getattr(self.device, "lockstep_port_handlers", None)
        if clock == "sim" and direct is not None:
            by_id = direct()
            if by_id:
                wire.direct(handler, by_id)           # the tick's SYNC and command skip handle()/poll layers
        self.device.boot(self.now())

    def now(self) -> float:
        return time.perf_counter() - self._t0 if self.clock == "real" else self.device.t

    def _on_frame(self, msg: can.Message) -> None:
        t = self.now()
        dev = self.device
        if self.clock == "real":
            due = dev.due_at()
            while due <= t:
                dev.poll(due)
                nxt = dev.due_at()
                if nxt <= due:
                    break
                due = nxt
        dev.handle(msg, t)
        dev.poll(t)

    def _on_frame_lockstep(self, msg: can.Message) -> None:
        """Lockstep: the device's own time is now (SYNC moves it), no timers fall due between frames."""
        dev = self.device
        t = dev.t
        dev.handle(msg, t)
        dev.poll(t)


def device_filters(layout: CanLayout, profile: str = DEFAULT_DEVICE_PROFILE) -> list[dict]:
    return load_device_profile(profile).device_filters(layout)
