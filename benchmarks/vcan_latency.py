#!/usr/bin/env python3
"""Measure python-can latency over a SocketCAN interface (default vcan0).

    ../shared/vcan-vm/run-in-vcan-vm.sh .venv/bin/python benchmarks/vcan_latency.py -n 2000

Prints p50/p99/max in microseconds for:
  send->recv      one process, two buses: time from just before tx.send() to rx.recv()
                  returning the frame (python-can send + kernel loopback + recv).
  send->kstamp    just before tx.send() to the kernel's receive timestamp of the frame
                  (SO_TIMESTAMPNS, msg.timestamp; wall clock, same host): the kernel part.
  ping-pong RTT   a responder in a separate process echoes every frame back (id+1);
                  time from before send() to the echo's recv() returning.

Inside the vcan VM the CPU is emulated (TCG): figures are 17-50x worse than native.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import time

import can

PING_ID, PONG_ID, STOP_ID = 0x100, 0x101, 0x1FF


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


def report(name: str, us: list[float]) -> None:
    print(f"{name:14s} n={len(us):6d}  p50={pct(us, 0.50):8.1f} us  p99={pct(us, 0.99):8.1f} us  "
          f"max={max(us):8.1f} us  mean={statistics.fmean(us):8.1f} us")


def one_way(channel: str, n: int, warmup: int) -> tuple[list[float], list[float]]:
    with can.Bus(interface="socketcan", channel=channel) as tx, \
         can.Bus(interface="socketcan", channel=channel,
                 can_filters=[{"can_id": PING_ID, "can_mask": 0x7FF, "extended": False}]) as rx:
        lat, kst = [], []
        for i in range(warmup + n):
            msg = can.Message(arbitration_id=PING_ID, is_extended_id=False, data=i.to_bytes(4, "little"))
            t_wall = time.time()
            t0 = time.perf_counter_ns()
            tx.send(msg)
            got = rx.recv(timeout=5.0)
            t1 = time.perf_counter_ns()
            if got is None or int.from_bytes(got.data, "little") != i:
                raise SystemExit(f"frame {i} lost or out of order: {got}")
            if i >= warmup:
                lat.append((t1 - t0) / 1e3)
                kst.append((got.timestamp - t_wall) * 1e6)
        return lat, kst


def responder(channel: str, ready) -> None:
    with can.Bus(interface="socketcan", channel=channel,
                 can_filters=[{"can_id": PING_ID, "can_mask": 0x7FF, "extended": False},
                              {"can_id": STOP_ID, "can_mask": 0x7FF, "extended": False}]) as bus:
        ready.set()
        while True:
            msg = bus.recv(timeout=30.0)
            if msg is None or msg.arbitration_id == STOP_ID:
                return
            bus.send(can.Message(arbitration_id=PONG_ID, is_extended_id=False, data=msg.data))


def ping_pong(channel: str, n: int, warmup: int) -> list[float]:
    ctx = mp.get_context("fork")
    ready = ctx.Event()
    proc = ctx.Process(target=responder, args=(channel, ready), daemon=True)
    proc.start()
    try:
        if not ready.wait(60):
            raise SystemExit("responder did not start")
        with can.Bus(interface="socketcan", channel=channel,
                     can_filters=[{"can_id": PONG_ID, "can_mask": 0x7FF, "extended": False}]) as bus:
            rtt = []
            for i in range(warmup + n):
                payload = i.to_bytes(4, "little")
                t0 = time.perf_counter_ns()
                bus.send(can.Message(arbitration_id=PING_ID, is_extended_id=False, data=payload))
                got = bus.recv(timeout=5.0)
                t1 = time.perf_counter_ns()
                if got is None or bytes(got.data) != payload:
                    raise SystemExit(f"pong {i} lost or wrong: {got}")
                if i >= warmup:
                    rtt.append((t1 - t0) / 1e3)
            bus.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False))
        return rtt
    finally:
        proc.join(10)
        if proc.is_alive():
            proc.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-n", type=int, default=2000, help="measured frames per test (default 2000)")
    ap.add_argument("--warmup", type=int, default=100, help="unmeasured frames first (default 100)")
    ap.add_argument("--channel", default="vcan0")
    a = ap.parse_args()
    lat, kst = one_way(a.channel, a.n, a.warmup)
    report("send->recv", lat)
    report("send->kstamp", kst)
    report("ping-pong RTT", ping_pong(a.channel, a.n, a.warmup))


if __name__ == "__main__":
    main()
