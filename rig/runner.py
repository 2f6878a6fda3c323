"""Setting up a run: the bus (embedded simulated device or an external one) and the loop."""
from __future__ import annotations

import uuid
from contextlib import contextmanager
from typing import Iterator

import can

from drivers.bus import BusOpenError, id_filters, open_bus
from drivers.inproc import InProcessWire
from sim_device.runner import DeviceRunner, InlineDevice, device_filters

from .config import RigConfig
from .loop import ControlLoop, RunResult
from .sink import SessionSink

EMBEDDED = "embedded"                 # simulated device inline on an in-process wire (default)
EMBEDDED_THREAD = "embedded:virtual"  # simulated device in a thread on python-can's virtual bus


def rig_filters(cfg: RigConfig) -> list[dict]:
    """Kernel filters for the frames the rig consumes."""
    return id_filters(cfg.layout.ids("encoder_position", "encoder_emcy", "encoder_heartbeat",
                                     "amplifier_status", "amplifier_emcy", "amplifier_heartbeat",
                                     "sim_truth"))


@contextmanager
def rig_bus(cfg: RigConfig, iface: str | None) -> Iterator[can.BusABC]:
    """The rig's bus; with ``iface`` None or 'embedded', a simulated device on an in-process bus."""
    if iface in (None, EMBEDDED):
        wire = InProcessWire("rig-embedded")
        bus = wire.bus(can_filters=rig_filters(cfg))
        InlineDevice(wire, cfg.layout, cfg.plant, cfg.sim, cfg.control.loop.clock, cfg.control.loop.period)
        try:
            yield bus
        finally:
            bus.shutdown()
    elif iface == EMBEDDED_THREAD:
        channel = f"rig-embedded-{uuid.uuid4().hex[:8]}"
        sim_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                          can_filters=device_filters(cfg.layout))
        bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False,
                      can_filters=rig_filters(cfg))
        device = DeviceRunner(sim_bus, cfg.layout, cfg.plant, cfg.sim, cfg.control.loop.clock,
                              cfg.control.loop.period).start()
        try:
            yield bus
        finally:
            device.stop()
            bus.shutdown()
            sim_bus.shutdown()
    else:
        bus = open_bus(iface, can_filters=rig_filters(cfg), bitrate=cfg.layout.spec.bitrate)
        try:
            yield bus
        finally:
            bus.shutdown()


def run(cfg: RigConfig, iface: str | None = None, sink: SessionSink | None = None) -> RunResult:
    with rig_bus(cfg, iface) as bus:
        return ControlLoop(cfg, bus, sink).run()


__all__ = ["run", "rig_bus", "BusOpenError", "EMBEDDED", "EMBEDDED_THREAD"]
