#!/usr/bin/env python3
"""Subscribe to every channel of a `rig run --live` server and count what arrives, like a
Foxglove app with all panels open (used by benchmarks/bench.py's live-cost runs).

    python benchmarks/live_subscribe.py PORT        # waits for the server, reads until it closes

Prints one JSON line: messages per topic, ticks carried by /live/state, whether they were
contiguous from tick 0.
"""
from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.live_client import Client  # noqa: E402


async def main(port: int) -> dict:
    c = await Client.connect(port, timeout=300)
    await c.subscribe(*sorted(c.channels))
    await c.read_to_the_end(timeout=24 * 3600)
    states = [m for m in c.messages.get("/live/state", []) if m.data["n"]]
    ks = [k for m in states for k in range(m.data["k0"], m.data["k0"] + m.data["n"])]
    # messages and ticks per whole second of the loop's schedule (k0 // 1000 of each batch's first
    # tick, at 1 kHz). Not by log time: that is the first tick's SYNC wall time, so the jitter of
    # the ticks a window boundary falls between moves a batch across it (24 or 26 in a second)
    t0 = states[0].log_time if states else 0
    secs = [m.data["k0"] // 1000 for m in states]
    whole = range(max(secs) if secs else 0)          # the last, partial second left out
    per_s = [sum(1 for s in secs if s == i) for i in whole]
    ticks_s = [sum(m.data["n"] for m, s in zip(states, secs) if s == i) for i in whole]
    return {"messages": {t: len(v) for t, v in c.messages.items()}, "ticks": len(ks),
            "contiguous": ks == list(range(len(ks))),
            "min_messages_per_s": min(per_s, default=0), "min_ticks_per_s": min(ticks_s, default=0),
            "mean_messages_per_s": (len(states) - 1) / ((states[-1].log_time - t0) * 1e-9) if len(states) > 1 else 0.0}


if __name__ == "__main__":
    print(json.dumps(asyncio.run(main(int(sys.argv[1])))), flush=True)
