#!/usr/bin/env python3
"""A PREVIEW of docs/foxglove/rig-layout.json's panels, drawn with matplotlib from the data a
real live session sent over the Foxglove WebSocket protocol (not a Foxglove screenshot: the
Foxglove app is not installed where this was made).

    python tools/live_preview.py                     # → docs/img/foxglove_layout_preview.png

It starts `rig run --clock real --live 127.0.0.1:PORT --live-tune --no-log` (6 s, FOH), connects
as a client, subscribes to the layout's topics, changes the reference amplitude at ~3 s and
sends one invalid gain (refused), then draws each panel from what it received.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.live_client import Client, free_port, start_rig  # noqa: E402

LAYOUT = ROOT / "docs" / "foxglove" / "rig-layout.json"


async def collect(duration: float, tmp: Path) -> tuple[Client, str]:
    port = free_port()
    proc = start_rig(tmp, port, "--clock", "real", "--duration", str(duration), "--no-log", "--live-tune")
    c = await Client.connect(port, proc)
    await c.subscribe("/live/state", "/live/timing", "/live/log")
    await c.until(lambda c: sum(m.data["n"] for m in c.messages.get("/live/state", [])) >= duration * 500)
    await c.set_parameters("amp", trajectory__amplitude=0.12)
    await c.set_parameters("bad", controller__gains=[94051.0, 23.028])
    await c.get_parameters("params")
    await c.read_to_the_end(timeout=duration + 60)
    out, _ = proc.communicate(timeout=60)
    return c, out


def cat(messages, field: str) -> np.ndarray:
    return np.array([np.nan if v is None else v for m in messages for v in m.data[field]], dtype=float)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "foxglove_layout_preview.png")
    ap.add_argument("--duration", type=float, default=6.0)
    args = ap.parse_args()
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        c, summary = asyncio.run(collect(args.duration, Path(d)))
    first = summary.strip().splitlines()[0] if summary.strip() else "no summary"
    if not first.endswith("completed"):
        print(f"the run did not complete, no preview written: {first}", file=sys.stderr)
        return 1
    titles = {k: v.get("foxglovePanelTitle", k) for k, v in json.loads(LAYOUT.read_text())["configById"].items()}
    st = [m for m in c.messages["/live/state"] if m.data["n"]]
    tm, logs = c.messages["/live/timing"], c.messages.get("/live/log", [])
    t = cat(st, "t")
    view = t >= t[-1] - 2.0                      # the last 2 s, as a following view would show
    fig = plt.figure(figsize=(15, 9.5), facecolor="#15151f")
    plt.rcParams.update({"text.color": "#e0e0e0", "axes.labelcolor": "#e0e0e0", "xtick.color": "#b0b0b0",
                         "ytick.color": "#b0b0b0", "axes.edgecolor": "#555555"})
    gs = fig.add_gridspec(3, 6, height_ratios=[1, 1, 1.05], hspace=0.45, wspace=0.6)

    def panel(pos, key):
        ax = fig.add_subplot(pos)
        ax.set_facecolor("#1e1e2a")
        ax.set_title(titles[key], fontsize=10, loc="left", color="#e0e0e0")
        ax.grid(color="#333344", lw=0.5)
        return ax

    ax = panel(gs[0, :3], "Plot!theta")
    ax.plot(t[view], cat(st, "theta_d")[view], color="#4e98e2", lw=1, label="θ_d (rad)")
    ax.plot(t[view], cat(st, "theta_raw")[view], color="#f5774d", lw=0.8, label="θ encoder (rad)")
    ax.legend(fontsize=7, loc="upper right", facecolor="#1e1e2a")
    ax = panel(gs[0, 3:], "Plot!error")
    ax.plot(t[view], cat(st, "error")[view] * 1e3, color="#e05d5d", lw=0.8, label="e = θ_d − θ (mrad)")
    ax.legend(fontsize=7, loc="upper right", facecolor="#1e1e2a")
    ax = panel(gs[1, :3], "Plot!voltage")
    vlim = st[-1].data["voltage_limit"]
    ax.plot(t[view], cat(st, "v_a")[view], color="#f5774d", lw=0.7, label="V_a command (V)")
    ax.plot(t[view], cat(st, "v_d")[view], color="#4e98e2", lw=1, label="V_d feed-forward (V)")
    for y in (vlim, -vlim):
        ax.axhline(y, color="#888888", lw=1, ls="--")
    ax.set_ylim(-1.2 * vlim, 1.2 * vlim)
    ax.legend(fontsize=7, loc="upper right", facecolor="#1e1e2a")
    ax = panel(gs[1, 3:], "Plot!timing")
    tt = np.array([m.log_time for m in tm], dtype=float)
    tt = (tt - tt[0]) * 1e-9
    for key, color, label in (("cpu_us", "#6bbf59", "rig CPU/tick p99 (µs)"),
                              ("lateness_us", "#4e98e2", "period jitter p99 (µs)"),
                              ("latency_us", "#f5774d", "SYNC→command p99 (µs)")):
        ax.plot(tt, [m.data["last_s"][key]["p99"] for m in tm], color=color, lw=1, label=label)
    ax2 = ax.twinx()
    ax2.step(tt, [m.data["overruns_last_s"] for m in tm], color="#e05d5d", lw=1, label="overruns (last s)")
    ax2.tick_params(colors="#e05d5d", labelsize=7)
    ax.legend(fontsize=7, loc="upper left", facecolor="#1e1e2a")
    ax.set_xlabel("s", fontsize=8)
    ax = panel(gs[2, :2], "Plot!hist")
    last = tm[-1].data
    edges = np.array(last["delay_edges_us"], dtype=float)
    ax.bar(edges, last["hist_latency"], width=25, align="edge", color="#f5774d", alpha=0.8, label="SYNC→command")
    ax.bar(edges, last["hist_lateness"], width=25, align="edge", color="#4e98e2", alpha=0.6, label="lateness")
    ax.set_xlim(0, 400)
    ax.set_xlabel("µs (bin start)", fontsize=8)
    ax.legend(fontsize=7, facecolor="#1e1e2a")
    ax = panel(gs[2, 2:5], "RosOut!events")
    ax.axis("off")
    lines = [m.data.get("message", "") for m in logs][-9:]
    ax.text(0.0, 1.0, "\n".join(line[:88] for line in lines), va="top", family="monospace", fontsize=7,
            transform=ax.transAxes, color="#d0d0d0")
    ax = panel(gs[2, 5], "Parameters!tuning")
    ax.axis("off")
    params = c.reply("params")
    rows = [f"{p['name']}\n   {p['value']}" for p in (params["parameters"] if params else [])]
    ax.text(0.0, 1.0, "\n".join(rows), va="top", family="monospace", fontsize=7, transform=ax.transAxes,
            color="#d0d0d0")
    fig.suptitle("PREVIEW of docs/foxglove/rig-layout.json, drawn with matplotlib from a real `rig run --live` "
                 "session's WebSocket data — not a Foxglove screenshot", fontsize=10, color="#ffcc66", y=0.985)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90, facecolor=fig.get_facecolor())
    n_ticks = len(t)
    print(f"{args.out}: {len(st)} state messages, {n_ticks} ticks, {len(tm)} timing messages, {len(logs)} log lines")
    print(summary.strip().splitlines()[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
