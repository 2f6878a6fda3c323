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
        self._theta_true_v = self.views["theta_true"]
        self._v_applied_v = self.views["v_applied"]

    def event(self, kind: str, **data: Any) -> None:
        t = self.k * self.period
        self.events.append((t, kind, data))
        self.sink.event(t, kind, **data)

    def on_truth(self, tick: int, angle: float) -> None:
        self._theta_true_v[tick] = angle

    def applied(self, tick: int, value: float) -> None:
        if tick >= 0:
            self._v_applied_v[tick] = value

    def stop_row(self, k: int, theta_d: float, raw: float | None = None) -> None:
        """The row of the tick a stop happened in has its time (and the angle that tripped it)."""
        self.t[k], self.theta_d[k] = k * self.period, theta_d
        if raw is not None:
            self.theta_raw[k] = raw
