"""A plain-text progress line with a time estimate, on stderr (no dependency)."""
from __future__ import annotations

import sys
import time
from typing import TextIO

WIDTH = 24


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class Progress:
    """``[#######.......]  120/1000 runs  12 %  34.2 runs/s  elapsed 0:03  left ~0:26``.

    On a terminal the line is redrawn in place; elsewhere (a log file, CI) a line is printed at
    most every ``every_s`` seconds and at the end.
    """

    def __init__(self, total: int, stream: TextIO | None = None, every_s: float = 2.0, label: str = "sweep") -> None:
        self.total, self.done, self.label = total, 0, label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self._last = -1e9

    def line(self) -> str:
        el = time.perf_counter() - self.t0
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(frac * WIDTH) + "." * (WIDTH - int(frac * WIDTH))
        rate = self.done / el if el > 0 else 0.0
        left = f"left ~{_hms((self.total - self.done) / rate)}" if rate > 0 and self.done < self.total else ""
        return (f"{self.label} [{bar}] {self.done}/{self.total} runs {frac * 100:3.0f} %  {rate:.1f} runs/s  "
                f"elapsed {_hms(el)}  {left}").rstrip()

    def update(self, n: int) -> None:
        self.done += n
        now = time.perf_counter()
        if self.tty:
            self.stream.write("\r" + self.line())
            self.stream.flush()
        elif now - self._last >= self.every_s or self.done >= self.total:
            self._last = now
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()
