"""Per-tick records of a run, preallocated so the 1 kHz loop only stores into arrays."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# name → dtype; NaN marks "no value" in float columns (e.g. no encoder sample at that tick)
TICK_FIELDS: dict[str, str] = {
    "t": "f8",             # scheduled tick time, s (k·T)
    "theta_d": "f8",       # reference at the sample instant, rad
    "theta_raw": "f8",     # encoder angle received at this tick, rad (NaN when missing)
    "theta_true": "f8",    # simulator's unquantised angle (NaN on real hardware)
    "sensed": "f8",        # output of the sensing stage, rad
    "velocity": "f8",      # velocity estimate, rad/s
    "error": "f8",         # θ_d − θ_raw at the sample instant, rad
    "v_d": "f8",           # feed-forward voltage, V
    "v_a": "f8",           # commanded armature voltage, V
    "v_applied": "f8",     # voltage the amplifier reports applying (previous status), V
    "lateness": "f8",      # tick start − ideal tick start, s
    "latency": "f8",       # SYNC sent → command sent, s
    "cpu": "f8",           # rig code time this tick: sample decoded → command built, plus logging, s
    "missed": "u1",        # 1: no encoder sample at this tick
}


@dataclass
class TickRecords:
    """``columns``, when given, are preallocated arrays to store into (e.g. in memory shared
    with the session writer process); they are initialised here like fresh ones."""
    capacity: int
    columns: dict[str, np.ndarray] = field(default_factory=dict)
    n: int = 0

    def __post_init__(self) -> None:
        given = self.columns
        self.columns = {}
        for name, dtype in TICK_FIELDS.items():
            col = given.get(name)
            if col is None:
                col = np.zeros(self.capacity, dtype=dtype)
            elif col.dtype != np.dtype(dtype) or col.shape != (self.capacity,):
                raise ValueError(f"tick column {name}: {col.dtype}{col.shape}, not {dtype}({self.capacity},)")
            else:
                col[:] = 0
            if dtype == "f8":
                col[:] = np.nan
            self.columns[name] = col

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name][: self.n]

    def as_dict(self) -> dict[str, np.ndarray]:
        return {k: v[: self.n] for k, v in self.columns.items()}
