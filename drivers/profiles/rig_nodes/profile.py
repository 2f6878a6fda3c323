"""``rig_nodes``: the rig's own CANopen layout (configs/can.yaml, docs/protocol.md).

The encoder echoes the SYNC counter in its TPDO, the amplifier takes a controlword plus a
16-bit voltage and reports statusword, current and applied voltage on every SYNC. Nothing is
configured over SDO: bring-up is NMT reset communication, both boot-ups, NMT start, enable.
"""
from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import Any

import can

from rig.drivers.profiles.rig_nodes.amplifier import AmplifierDriver
from rig.drivers.bus import bus_error_text, id_filters
from rig.drivers.profiles.rig_nodes.encoder import EncoderDriver
from rig.drivers.profiles.rig_nodes.master import Master
from rig.drivers.canopen_ids import (EMCY_NO_ERROR, NMT_RESET_COMM, NMT_START, NMT_STOP, STATE_BOOTUP,
                                     STATE_OPERATIONAL, STATE_STOPPED, emcy_text)
from rig.drivers.profiles.rig_nodes.protocol import (ENC_FAULT, ENC_INVALID, ENC_READY, SW_FAULT, SW_OPERATION_ENABLED,
                                                     SW_READY, SW_VOLTAGE_LIMIT, SW_WARNING, CanLayout, load_layout)
from rig.drivers.system import FrameStats, HardwareFault, KernelSync, Sample, SyncedSystem, SystemObserver, SystemTiming

CONFIG_FILE = "can.yaml"
DISABLE_ATTEMPTS, DISABLE_RETRY_S = 3, 0.005   # the amplifier-off command is retried on a bus error
BRING_UP_SLICE_S = 0.05   # a bring-up wait looks at stop requests (signals) this often
# statusword bits this layout defines (docs/protocol.md); any other bit set marks the frame malformed
SW_DEFINED = SW_READY | SW_OPERATION_ENABLED | SW_FAULT | SW_WARNING | SW_VOLTAGE_LIMIT
ENC_RESERVED = 0xFF & ~(ENC_READY | ENC_FAULT | ENC_INVALID)
ENC_NOT_VALID = ENC_FAULT | ENC_INVALID
SW_RESERVED = 0xFFFF & ~SW_DEFINED


def load_config(path: Path | str) -> CanLayout:
    return load_layout(path)


def input_mode(layout: CanLayout) -> str:
    """The plant's input: the amplifier's voltage."""
    return "voltage"


def rig_filters(layout: CanLayout, kernel_sync: bool = False) -> list[dict]:
    """Kernel filters for the frames the rig consumes (with kernel SYNC, the SYNC itself)."""
    names = ["encoder_position", "encoder_emcy", "encoder_heartbeat", "amplifier_status", "amplifier_emcy",
             "amplifier_heartbeat", "sim_truth"] + (["sync"] if kernel_sync else [])
    return id_filters(layout.ids(*names))


def bitrate(layout: CanLayout) -> int:
    return layout.spec.bitrate


def counts_per_rev(layout: CanLayout) -> int:
    return layout.counts_per_rev


def used_ids(layout: CanLayout) -> dict[int, str]:
    return {codec.cob_id: name for name, codec in layout.codecs.items()}


class System(SyncedSystem):
    """The encoder and amplifier nodes of configs/can.yaml on one bus, with the rig as master."""

    name = "rig_nodes"

    def __init__(self, bus: can.BusABC, timing: SystemTiming, observer: SystemObserver,
                 stats: FrameStats, layout: CanLayout, direction: int = 1) -> None:
        super().__init__(bus, timing, observer, stats)
        # at most 29 instance attributes: CPython 3.11 keeps an instance's attributes inline (and its
        # per-tick loads and method calls specialised) only up to that many; the layout is the amp's
        self.encoder = EncoderDriver(layout)
        self.amp = AmplifierDriver(layout, bus)
        self.master = Master(layout, bus)
        self.write = self.amp.send           # write(v) is the amplifier's command: one call layer less per tick
        self._enc_id = self.encoder.position_id
        self._enc_dlc = layout.encoder_position.dlc
        self._enc_unpack = layout.encoder_position.unpack
        # rig.yaml encoder.direction: θ = direction × count × 2π/cpr (the count as the encoder sends
        # it); held in the sign only, no attribute more (the 29 above)
        self._rad_per_count = direction * layout.rad_per_count
        st = layout.amplifier_status
        self._st_unpack, self._st_scales = st.unpack, st.scales
        self._truth_unpack = layout.sim_truth.unpack
        self._hb_every = max(1, round(layout.spec.heartbeat_period_ms / 1000.0 / timing.period))
        if timing.wall_heartbeat and not timing.lockstep:
            # an external bus on the real clock: the bus sends it on wall time (activate), read() never
            # does (k % _hb_every is 0 only at k = 0). In lockstep read() sends it on simulated ticks
            # as well, for a device that counts simulated time (extra heartbeats are harmless)
            self._hb_every = 1 << 62
        # kernel SYNC (loop.sync_source: kernel): the shared producer/pacing of drivers/system.py
        self.kernel_sync = KernelSync(bus, layout.sync.cob_id, layout.spec.sync_counter_overflow, timing) \
            if timing.kernel_sync else None
        if timing.lockstep and self.kernel_sync is None:
            self.read = self._read_lockstep  # the same steps, without the other modes' branches
        self._dispatch = {layout.codecs[name].cob_id: (name, layout.codecs[name].dlc, handler) for name, handler in (
            ("amplifier_status", self._on_amp_status),
            ("amplifier_emcy", functools.partial(self._on_emcy, "amplifier")),
            ("encoder_emcy", functools.partial(self._on_emcy, "encoder")),
            ("amplifier_heartbeat", self.amp.handle_heartbeat),
            ("encoder_heartbeat", self.encoder.handle_heartbeat),
            ("sim_truth", self._on_truth),
        )}

    @property
    def layout(self) -> CanLayout:
        return self.amp.layout

    @property
    def sync_stamps(self):
        """Kernel SYNC: each tick's SYNC kernel receive time; None with the rig's own SYNC."""
        return None if self.kernel_sync is None else self.kernel_sync.stamps

    # -- lifecycle --
    def configure(self) -> None:
        """NMT reset communication, then wait for both nodes' boot-up messages.

        A CANopen node answers the reset with a boot-up heartbeat; one that powers up while
        the rig listens sends it too. Either way the node is then listening, so the NMT
        start, the enable and the first SYNC that follow reach it (another process, a
        slow machine or the lab rig), and a missing node is a clear stop, not lost samples.
        """
        lay = self.layout
        pending = {lay.encoder_heartbeat.cob_id: ("encoder", lay.nodes.encoder),
                   lay.amplifier_heartbeat.cob_id: ("amplifier", lay.nodes.amplifier)}
        timeout = self.timing.startup_timeout
        self.master.nmt(NMT_RESET_COMM, 0)
        deadline = time.perf_counter() + timeout
        while pending:
            self.check_abort()
            remaining = deadline - time.perf_counter()
            msg = self.bus.recv(min(remaining, BRING_UP_SLICE_S)) if remaining > 0.0 else None
            if msg is None and deadline - time.perf_counter() > 0.0:
                continue
            if msg is None:
                missing = ", ".join(f"{name} (node 0x{node:02X})" for name, node in pending.values())
                raise HardwareFault(f"no boot-up from {missing} within loop.startup_timeout {timeout:g} s "
                                    f"of NMT reset communication: is the device (sim-device) on this bus?")
            boot_up = msg.arbitration_id in pending and not msg.is_error_frame and \
                len(msg.data) >= 1 and msg.data[0] == STATE_BOOTUP
            if boot_up:
                name, _node = pending.pop(msg.arbitration_id)
                self.observer.on_event("boot_up", node=name)
            self._handle_other(msg)

    def activate(self) -> None:
        # the drive's state is judged from its first status (SYNC 0): this layout reports on SYNC only
        self.master.heartbeat(STATE_OPERATIONAL)
        if self.timing.wall_heartbeat:
            self.master.wall.start(STATE_OPERATIONAL)
        self.master.nmt(NMT_START, 0)
        self.amp.enable(0.0)
        if self.kernel_sync is not None:
            self.kernel_sync.start()

    def deactivate(self) -> tuple[bool, str]:
        """Amplifier off, NMT stop, stopped heartbeat; each step tried even if one before failed."""
        failed = self.stop_sync_producer()
        problem = self.master.wall.stop()
        failed += [problem] if problem else []
        for attempt in range(DISABLE_ATTEMPTS):
            try:
                self.amp.disable()
                break
            except (can.CanError, OSError) as exc:
                if attempt + 1 == DISABLE_ATTEMPTS:
                    failed.append(f"amplifier disable not sent ({bus_error_text(exc)})")
                else:
                    time.sleep(DISABLE_RETRY_S)
        for what, send in (("NMT stop", lambda: self.master.nmt(NMT_STOP, 0)),
                           ("stopped heartbeat", lambda: self.master.heartbeat(STATE_STOPPED))):
            try:
                send()
            except (can.CanError, OSError) as exc:
                failed.append(f"{what} not sent ({bus_error_text(exc)})")
        if failed:
            return False, "FAILED: " + "; ".join(failed) + " — the amplifier's master watchdog must cut the output"
        return True, "amplifier disabled (0 V, controlword shutdown), NMT stop sent"

    # -- per tick --
    def read(self, k: int) -> Sample:
        """SYNC k (and the master heartbeat when due), then this SYNC's encoder answer.

        Lockstep: the previous SYNC's status is waited for first when the drive has been
        reporting, so each status is credited to its own SYNC however slow the device is."""
        if self.timing.lockstep and self.status_seen == self._status_tick - 1 >= 0:
            self._await_status()
        ks = self.kernel_sync
        if ks is None:               # Master.sync(), inline: the counter and the frame are the master's
            m = self.master
            counter = m.counter = m.counter % m.overflow + 1
            m.sync_frame.data[0] = counter
            self.bus.send(m.sync_frame)
        else:
            counter = self._kernel_sync(k)
        self._status_tick = k
        if k % self._hb_every == 0 and k:
            self.master.heartbeat(STATE_OPERATIONAL)
        s = self.sample
        s.tick, s.received, s.valid, s.late = k, False, False, 0
        timing = self.timing
        lockstep = timing.lockstep
        clock, recv, enc_id, answer = time.perf_counter, self.bus.recv, self._enc_id, self._answer
        # lockstep: what is queued already is taken without reading the clock (an inline device has
        # answered inside the SYNC's send); the wait's deadline starts when the queue first runs dry
        deadline = None if lockstep and ks is None else \
            (clock() if ks is None else s.sync_clock) + timing.answer_timeout
        while True:
            if deadline is None:
                msg = recv(0.0)
                if msg is None:
                    deadline = clock() + timing.answer_timeout
                    continue
            else:
                remaining = deadline - clock()
                if remaining <= 0.0 and not lockstep:
                    break
                msg = recv(remaining if remaining > 0.0 else 0.0)
                if msg is None:
                    break
            if msg.arbitration_id == enc_id and not (msg.is_extended_id or msg.is_remote_frame
                                                     or msg.is_error_frame):
                answered = answer(msg.data, msg.timestamp, counter)
                if answered:
                    break
                if answered is False:
                    self._stale()
                    s.late += 1
            else:
                if ks is not None and ks.is_sync(msg):
                    ks.pending = msg               # kernel SYNC: the next tick began, this answer is late
                    break
                self._handle_other(msg)
        return s

    def _read_lockstep(self, k: int) -> Sample:
        """read() in lockstep with the rig's own SYNC (every study, sweep and lockstep run): the
        same frames, checks and counts as read(), without the kernel SYNC's and real clock's branches."""
        if self.status_seen == self._status_tick - 1 >= 0:
            self._await_status()
        m = self.master                  # Master.sync(), inline
        counter = m.counter = m.counter % m.overflow + 1
        sync = m.sync_frame
        sync.data[0] = counter
        bus = self.bus
        bus.send(sync)
        self._status_tick = k
        if k % self._hb_every == 0 and k:
            m.heartbeat(STATE_OPERATIONAL)
        s = self.sample
        s.tick, s.received, s.valid, s.late = k, False, False, 0
        recv, enc_id, q = bus.recv, self._enc_id, self._rx_queue
        # what is queued already is taken without reading the clock (an inline device has answered
        # inside the SYNC's send); the wait's deadline starts when the queue first runs dry
        deadline = None
        while True:
            if deadline is None:
                msg = q.popleft() if q else recv(0.0)      # the wire's queue: recv(0.0), without a call
                if msg is None:
                    deadline = time.perf_counter() + self.timing.answer_timeout
                    continue
            else:
                remaining = deadline - time.perf_counter()
                msg = recv(remaining if remaining > 0.0 else 0.0)
                if msg is None:
                    return s
            if msg.arbitration_id == enc_id and not (msg.is_extended_id or msg.is_remote_frame
                                                     or msg.is_error_frame):
                answer = self._answer            # (a call through a local: an instance attribute's
                answered = answer(msg.data, msg.timestamp, counter)   # call is not specialised by 3.11)
                if answered:
                    return s
                if answered is False:
                    self._stale()
                    s.late += 1
            else:
                self._handle_other(msg)

    def write(self, command: float) -> None:
        self.amp.send(command)       # (replaced by the amplifier's own send on each instance)

    def _kernel_sync(self, k: int) -> int:
        """Wait for the kernel's next SYNC (the loop paces itself on it); its counter."""
        counter = self.master.counter = self.kernel_sync.wait(k, self.sample, self._leftover)
        return counter

    def describe(self) -> dict[str, Any]:
        return {"profile": self.name, "layout": self.layout.source, "encoder_direction": 1 if self._rad_per_count > 0 else -1,
                "sync_source": "kernel" if self.kernel_sync is not None else "python"}

    # -- frames --
    def _answer(self, data: bytes | bytearray, timestamp: float, counter: int) -> bool | None:
        """The encoder-answer rule of this layout (docs/protocol.md), for a data frame with the
        encoder's COB-ID: a wrong length or a reserved status bit set is malformed (counted; None);
        an echoed SYNC counter other than ``counter`` answers an earlier SYNC (False: the caller
        counts it stale); else it is this tick's sample, stored in ``self.sample`` (True)."""
        if len(data) != self._enc_dlc:
            self._malformed("encoder_position")
            return None
        unpack = self._enc_unpack            # (through a local: see _read_lockstep)
        counts, echoed, status = unpack(data)
        if status & ENC_RESERVED:
            self._malformed("encoder_position")
            return None
        if echoed != counter:
            return False
        s = self.sample
        s.counts, s.angle, s.timestamp = counts, counts * self._rad_per_count, timestamp
        s.received, s.valid = True, not status & ENC_NOT_VALID
        self._truth_tick = s.tick
        self.encoder.frames += 1
        return True

    def _on_amp_status(self, data: bytes, ts: float) -> None:
        unpack = self._st_unpack            # (through a local: see _read_lockstep)
        sw, i_raw, v_raw = unpack(data)
        if sw & SW_RESERVED:
            self._malformed("amplifier_status")     # reserved bits set: not a status this layout sends
            return
        d = self.drive
        known = self.amp.status_bits
        bits = known.get(sw)
        if bits is None:                 # a statusword not seen before (a handful per run)
            bits = known[sw] = _status_bits(sw)
        enabled, fault, d.limiting, d.state = bits
        d.tick = self.status_seen = self._status_tick
        d.word, d.enabled, d.fault = sw, enabled, fault
        scales = self._st_scales
        d.applied, d.current = v_raw * scales[2], i_raw * scales[1]
        self.amp.frames += 1
        on_status = self.observer.on_drive_status
        on_status(d)
        if fault:
            self.raise_fault(f"amplifier reports fault (statusword 0x{sw:04X}, last EMCY: "
                             f"{emcy_text(self.amp.emcy_code) if self.amp.emcy_code else 'none'})")

    def _on_emcy(self, node: str, data: bytes, ts: float) -> None:
        code = (self.amp if node == "amplifier" else self.encoder).handle_emcy(data, ts)
        if code is None:
            return
        self.observer.on_event("emcy", node=node, code=code, text=emcy_text(code))
        if code != EMCY_NO_ERROR:
            self.raise_fault(f"{node} EMCY 0x{code:04X}: {emcy_text(code)}")

    def _late_position(self, msg: can.Message) -> bool:
        # counter -1 is never echoed (0..255 on the wire): a well-formed answer is False, stale
        return self._answer(msg.data, msg.timestamp, -1) is not None


def _status_bits(sw: int) -> tuple[bool, bool, bool, str]:
    """(enabled, fault, limiting, state name) of a statusword of this layout."""
    enabled, fault = (sw & SW_OPERATION_ENABLED) != 0, (sw & SW_FAULT) != 0
    return enabled, fault, (sw & SW_VOLTAGE_LIMIT) != 0, \
        "operation enabled" if enabled and not fault else _state_name(sw)


def _state_name(sw: int) -> str:
    if sw & SW_FAULT:
        return "fault"
    if sw & SW_OPERATION_ENABLED:
        return "operation enabled"
    return "ready" if sw & SW_READY else "not ready"
