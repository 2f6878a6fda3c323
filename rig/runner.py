"""Setting up a run: the bus (embedded simulated device or an external one) and the loop."""
from __future__ import annotations

import uuid
from contextlib import ExitStack, contextmanager
from typing import Callable, Iterator

import can

from rig.drivers.bus import BusOpenError, open_bus
from rig.drivers.inproc import InProcessWire
from rig.sim_device.runner import DeviceRunner, InlineDevice, device_filters

from rig.config.load import RigConfig
from rig.drivers.profiles import load_profile

from rig.control.hardware import rig_filters
from rig.control.loop import ControlLoop, RunResult
from rig.control.sink import SessionSink
from rig.startup import deferred_signals

EMBEDDED = "embedded"                 # simulated device inline on an in-process wire (default)
EMBEDDED_THREAD = "embedded:virtual"  # simulated device in a thread on python-can's virtual bus


KERNEL_SYNC_NEEDS_SOCKETCAN = ("loop.sync_source: kernel needs a SocketCAN interface (vcan0, can0): the kernel's "
                               "broadcast manager sends the SYNC; embedded and other buses use sync_source: python")


def is_external(iface: str | None) -> bool:
    """Whether ``iface`` is a bus of other devices (sim-device or real nodes), not the embedded
    simulated device: there the master heartbeat goes out on wall time (SystemTiming.wall_heartbeat)."""
    return iface not in (None, EMBEDDED, EMBEDDED_THREAD)


def needs_device_thread(cfg: RigConfig) -> bool:
    """Real clock with encoder latency/jitter injected: the delayed answers need the device's timer."""
    f = cfg.sim.faults
    return cfg.control.loop.clock == "real" and (f.encoder_latency_s > 0 or f.encoder_jitter_s > 0)


@contextmanager
def rig_bus(cfg: RigConfig, iface: str | None, all_frames: bool = False) -> Iterator[can.BusABC]:
    """The rig's bus; with ``iface`` None or 'embedded', a simulated device on an in-process bus.
    ``all_frames``: no receive filter (rig probe listens to every node), else the profile's.

    Inline on a closed in-process wire (the device answers inside the rig's send, so an empty
    queue is final: a lost frame costs no wall time, and a faulty lockstep run is as
    deterministic as a clean one). Real-clock encoder latency needs a timer, which the inline
    device has not (it acts only when a frame arrives): then, or with 'embedded:virtual', the
    device runs in its own thread on python-can's virtual bus.
    """
    kernel_sync = cfg.control.loop.sync_source == "kernel"
    filters = None if all_frames else rig_filters(cfg)
    if kernel_sync and iface in (None, EMBEDDED, EMBEDDED_THREAD):
        raise BusOpenError(KERNEL_SYNC_NEEDS_SOCKETCAN)
    with ExitStack() as stack:

        def opened(make: Callable[[], can.BusABC], defer: bool = True) -> can.BusABC:
            """A bus whose shutdown is registered before a signal can land: a SIGINT/SIGTERM
            during start-up then unwinds through it (never python-can's "not properly shut down").
            ``defer`` False for a hardware interface, whose opening may block: Ctrl-C must still
            interrupt it (the bus is registered the instant it exists)."""
            if not defer:
                bus = make()
                stack.callback(bus.shutdown)
                return bus
            with deferred_signals():
                bus = make()
                stack.callback(bus.shutdown)
            return bus

        if iface in (None, EMBEDDED) and not needs_device_thread(cfg):
            wire = InProcessWire("rig-embedded", closed=True)
            bus = opened(lambda: wire.bus(can_filters=filters))
            InlineDevice(wire, cfg.hardware_config, cfg.plant, cfg.sim, cfg.control.loop.clock,
                         cfg.control.loop.period, profile=cfg.hardware)
        elif iface in (None, EMBEDDED, EMBEDDED_THREAD):
            channel = f"rig-embedded-{uuid.uuid4().hex[:8]}"
            sim_bus = opened(lambda: can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                                             can_filters=device_filters(cfg.hardware_config, cfg.hardware)))
            bus = opened(lambda: can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                                         can_filters=filters))
            runner = DeviceRunner(sim_bus, cfg.hardware_config, cfg.plant, cfg.sim, cfg.control.loop.clock,
                                  cfg.control.loop.period, profile=cfg.hardware)
            with deferred_signals():
                device = runner.start()
                stack.callback(device.stop)      # (exits first: the device stops before the buses shut)
        else:
            bus = opened(lambda: open_bus(iface, can_filters=filters,
                                          bitrate=load_profile(cfg.hardware).bitrate(cfg.hardware_config)),
                         defer=False)
            if kernel_sync and type(bus).__name__ != "SocketcanBus":
                raise BusOpenError(KERNEL_SYNC_NEEDS_SOCKETCAN)
        yield bus


def run(cfg: RigConfig, iface: str | None = None, sink: SessionSink | None = None) -> RunResult:
    with rig_bus(cfg, iface) as bus:
        return ControlLoop(cfg, bus, sink, external_bus=is_external(iface)).run()


__all__ = ["run", "rig_bus", "is_external", "BusOpenError", "EMBEDDED", "EMBEDDED_THREAD"]
