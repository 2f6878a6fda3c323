"""Fault injection for the simulated device: what a bad bus or a sick node does to the rig.

Every fault is drawn from one seeded RNG, so a lockstep run with faults is exactly
repeatable. Faults act at the device's edge (frames in, frames out); the physics and the
CANopen behaviour behind them stay the real ones. The device's clock decides when things
happen: in lockstep a delayed answer is released at the first SYNC at or after its due
time (the rig's wait takes no simulated time, so any positive delay makes it late by
ceil(delay / T) ticks); in real time the runner wakes up exactly at the due time.
"""
from __future__ import annotations

import heapq
import random
from collections import Counter
from dataclasses import dataclass
from typing import Annotated, Callable, Literal

import can
from pydantic import Field

from rig.drivers.profiles.rig_nodes.protocol import CanLayout

# frames the simulated device sends, and those it receives (names in configs/can.yaml)
DEVICE_TX_FRAMES = ("encoder_position", "sim_truth", "amplifier_status", "amplifier_emcy",
                    "encoder_heartbeat", "amplifier_heartbeat")
DEVICE_RX_FRAMES = ("sync", "amplifier_command", "nmt", "master_heartbeat")
ENCODER_ANSWER = ("encoder_position", "sim_truth")      # what encoder latency delays
CorruptKind = Literal["dlc", "payload", "id", "mixed"]
TxFrame = Literal[DEVICE_TX_FRAMES]            # a frame the device sends
RxFrame = Literal[DEVICE_RX_FRAMES]            # a frame the device receives
Rate = Annotated[float, Field(ge=0, le=1)]     # a fraction of frames
Delay = Annotated[float, Field(ge=0, le=1)]    # s
_KINDS = ("dlc", "payload", "id")


@dataclass(frozen=True)
class FaultConfig:
    """The ``faults:`` section of configs/sim.yaml (all off by default)."""

    seed: Annotated[int, Field(ge=0)] = 0  # RNG seed: same seed, same faults
    drop_rx_rate: Rate = 0.0               # fraction of the rig's frames (rx_frames) the device never sees
    drop_tx_rate: Rate = 0.0               # fraction of the device's frames (tx_frames) lost on the way out
    rx_frames: tuple[RxFrame, ...] = ()    # frames drop_rx_rate applies to; empty: all the device receives
    tx_frames: tuple[TxFrame, ...] = ()    # frames drop_tx_rate/corrupt_rate apply to; empty: all but sim_truth
    encoder_latency_s: Delay = 0.0         # added delay of every encoder answer (position + truth), s
    encoder_jitter_s: Delay = 0.0          # plus a uniform random 0..jitter, s
    stall_after_s: Annotated[float, Field(ge=0)] | None = None   # device time after which it transmits nothing more
    corrupt_rate: Rate = 0.0               # fraction of the device's frames (tx_frames) corrupted
    corrupt_kind: CorruptKind = "dlc"      # dlc: wrong length | payload: random bytes | id: unknown CAN id
    amp_fault_at_s: Annotated[float, Field(ge=0)] | None = None  # device time at which the amplifier faults (EMCY, output off)
    amp_fault_code: Annotated[int, Field(ge=1, le=0xFFFF)] = 0x2310   # its CiA 301 error code (0x2310 over-current)

    @property
    def active(self) -> bool:
        """Whether any frame-level fault is on (the amplifier fault is the device's own business)."""
        return bool(self.drop_rx_rate or self.drop_tx_rate or self.corrupt_rate or self.encoder_latency_s
                    or self.encoder_jitter_s or self.stall_after_s is not None)


class FaultInjector:
    """Sits between a SimDevice and its bus; counts what it did, per frame name."""

    def __init__(self, cfg: FaultConfig, layout: CanLayout, send: Callable[[can.Message], None]) -> None:
        self.cfg = cfg
        self.rng = random.Random(cfg.seed)
        self._send = send
        self.now = 0.0
        codecs = layout.codecs
        self._names = {c.cob_id: name for name, c in codecs.items()}
        tx = cfg.tx_frames or tuple(n for n in DEVICE_TX_FRAMES if n != "sim_truth")
        self._tx_ids = frozenset(codecs[n].cob_id for n in tx)
        self._rx_ids = frozenset(codecs[n].cob_id for n in (cfg.rx_frames or DEVICE_RX_FRAMES))
        delayed = cfg.encoder_latency_s > 0 or cfg.encoder_jitter_s > 0
        self._delay_ids = frozenset(codecs[n].cob_id for n in ENCODER_ANSWER) if delayed else frozenset()
        self._truth_id = codecs["sim_truth"].cob_id
        self._answer_delay = 0.0
        used = {c.cob_id for c in codecs.values()}
        self._free_ids = [i for i in range(0x001, 0x800) if i not in used]
        self._pending: list[tuple[float, int, can.Message]] = []
        self._seq = 0
        self.dropped_rx: Counter[str] = Counter()
        self.dropped_tx: Counter[str] = Counter()
        self.corrupted: Counter[str] = Counter()
        self.delayed: Counter[str] = Counter()
        self.muted: Counter[str] = Counter()      # not sent because the device stalled

    def name(self, cob_id: int) -> str:
        return self._names.get(cob_id, f"0x{cob_id:03X}")

    # -- frames in --
    def drop_rx(self, msg: can.Message) -> bool:
        """True if this frame from the rig is lost before the device sees it."""
        if (self.cfg.drop_rx_rate and msg.arbitration_id in self._rx_ids
                and self.rng.random() < self.cfg.drop_rx_rate):
            self.dropped_rx[self.name(msg.arbitration_id)] += 1
            return True
        return False

    # -- frames out --
    @property
    def stalled(self) -> bool:
        return self.cfg.stall_after_s is not None and self.now >= self.cfg.stall_after_s

    def send(self, msg: can.Message) -> None:
        """The device's send: stall, drop, corrupt and delay, in that order."""
        cfg, cob = self.cfg, msg.arbitration_id
        if self.stalled:
            self.muted[self.name(cob)] += 1
            return
        if cob in self._tx_ids:
            if cfg.drop_tx_rate and self.rng.random() < cfg.drop_tx_rate:
                self.dropped_tx[self.name(cob)] += 1
                return
            if cfg.corrupt_rate and self.rng.random() < cfg.corrupt_rate:
                self.corrupted[self.name(cob)] += 1
                msg = self._corrupt(msg)
        if cob in self._delay_ids:
            # one delay per answer: the truth frame follows its position frame
            if cob == self._truth_id:
                delay = self._answer_delay
            else:
                delay = self._answer_delay = cfg.encoder_latency_s + cfg.encoder_jitter_s * self.rng.random()
            if delay > 0.0:
                self.delayed[self.name(cob)] += 1
                self._seq += 1
                heapq.heappush(self._pending, (self.now + delay, self._seq, _copy(msg)))
                return
        self._send(msg)

    def _corrupt(self, msg: can.Message) -> can.Message:
        kind = self.cfg.corrupt_kind
        if kind == "mixed":
            kind = self.rng.choice(_KINDS)
        data = bytes(msg.data)
        cob = msg.arbitration_id
        if kind == "dlc":
            n = self.rng.choice([i for i in range(9) if i != len(data)])
            data = (data + self.rng.randbytes(8))[:n]
        elif kind == "payload":
            data = self.rng.randbytes(len(data))
        else:
            cob = self.rng.choice(self._free_ids)
        return can.Message(arbitration_id=cob, is_extended_id=False, data=data)

    # -- the delay queue --
    def due(self) -> float | None:
        """Device time at which the next delayed frame is due, if any."""
        return self._pending[0][0] if self._pending else None

    def release(self, now: float) -> None:
        """Send the delayed frames due by ``now`` (in due order)."""
        pending = self._pending
        while pending and pending[0][0] <= now:
            _, _, msg = heapq.heappop(pending)
            if self.stalled:
                self.muted[self.name(msg.arbitration_id)] += 1
            else:
                self._send(msg)

    def summary(self) -> dict[str, dict[str, int]]:
        return {name: dict(c) for name, c in (("dropped_rx", self.dropped_rx), ("dropped_tx", self.dropped_tx),
                                               ("corrupted", self.corrupted), ("delayed", self.delayed),
                                               ("muted", self.muted)) if c}


def _copy(msg: can.Message) -> can.Message:
    """The device reuses its message objects; a frame kept for later needs its own."""
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       data=bytes(msg.data))
