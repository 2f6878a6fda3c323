"""What a run keeps: every tick's state in preallocated columns, the events, and the sink.

The recorder is the loop's :class:`rig.drivers.system.SystemObserver` for what the hardware
reports asynchronously (true angle, drive status, events), and stores each tick's row. The
sink only enqueues (the MCAP writer encodes in its own process), so nothing here blocks.
"""
from __future__ import annotations

from typing import Any

from .records import TickRecords
from .sink import NullSink, SessionSink


class Recorder:
    def __init__(self, n_ticks: int, period: float, sink: SessionSink | None = None) -> None:
        self.records = TickRecords(n_ticks)
        self.sink = sink or NullSink()
        self.period = period
        self.events: list[tuple[float, str, dict]] = []
        self.k = 0                      # the tick events are stamped with
        cols = self.records.columns
        (self.t, self.theta_d, self.theta_raw, self.theta_true, self.sensed, self.velocity, self.error,
         self.v_d, self.v_a, self.v_applied, self.lateness, self.latency, self.cpu, self.missed) = (
            cols[n] for n in ("t", "theta_d", "theta_raw", "theta_true", "sensed", "velocity", "error", "v_d",
                              "v_a", "v_applied", "lateness", "latency", "cpu", "missed"))

    def event(self, kind: str, **data: Any) -> None:
        t = self.k * self.period
        self.events.append((t, kind, data))
        self.sink.event(t, kind, **data)

    def on_truth(self, tick: int, angle: float) -> None:
        self.theta_true[tick] = angle

    def applied(self, tick: int, value: float) -> None:
        if tick >= 0:
            self.v_applied[tick] = value

    def stop_row(self, k: int, theta_d: float, raw: float | None = None) -> None:
        """The row of the tick a stop happened in has its time (and the angle that tripped it)."""
        self.t[k], self.theta_d[k] = k * self.period, theta_d
        if raw is not None:
            self.theta_raw[k] = raw
