"""What a run keeps: every tick's state in preallocated columns, the events, and the sink.

The recorder stores each tick's row and the events; what the hardware reports asynchronously
(true angle, drive status) the loop's observer stores straight into its columns, through
``views``. The sink only enqueues (the MCAP writer encodes in its own process), so nothing
here blocks.
"""
from __future__ import annotations

from typing import Any

from rig.control.records import TickRecords
from rig.control.sink import NullSink, SessionSink


class Recorder:
    def __init__(self, n_ticks: int, period: float, sink: SessionSink | None = None) -> None:
        self.sink = sink or NullSink()
        # a session writer keeps the columns in memory its own process reads (no copying here)
        shared = getattr(self.sink, "tick_columns", None)
        self.records = TickRecords(n_ticks, shared(n_ticks) if shared is not None else {})
        self.period = period
        self.events: list[tuple[float, str, dict]] = []
        self.k = 0                      # the tick events are stamped with
        cols = self.records.columns
        (self.t, self.theta_d, self.theta_raw, self.theta_true, self.sensed, self.velocity, self.error,
         self.v_d, self.v_a, self.v_applied, self.lateness, self.latency, self.cpu, self.missed) = (
            cols[n] for n in ("t", "theta_d", "theta_raw", "theta_true", "sensed", "velocity", "error", "v_d",
                              "v_a", "v_applied", "lateness", "latency", "cpu", "missed"))
        # the 1 kHz path stores through memoryviews of the same buffers: a memoryview item store
        # is ~6x cheaper than a numpy one, and the columns (read by the session writer process) see it at once
        self.views = {name: memoryview(col) for name, col in cols.items()}

    def event(self, kind: str, **data: Any) -> None:
        t = self.k * self.period
        self.events.append((t, kind, data))
        self.sink.event(t, kind, **data)

    def stop_row(self, k: int, theta_d: float, raw: float | None = None) -> None:
        """The row of the tick a stop happened in has its time (and the angle that tripped it)."""
        self.t[k], self.theta_d[k] = k * self.period, theta_d
        if raw is not None:
            self.theta_raw[k] = raw
