"""The hardware interface the control loop sees: one system component per CAN bus.

Modelled on ros2_control's SystemInterface. A *system* owns everything that is per bus —
NMT, boot-up, SYNC, heartbeats, COB-ID dispatch, frame codecs, SDO set-up — and shows the
loop only a lifecycle and two calls per tick:

    configure()        bring-up: find the nodes, configure them (NMT, SDO, PDO mapping)
    activate()         start them and enable the drive
    poll()             handle what arrived between ticks (status, truth, heartbeats, EMCY)
    read(k) -> Sample  tick k: trigger the sample (SYNC) and collect the encoder's answer
    write(volts)       the command of tick k
    finish()           collect the last tick's late status/truth frames
    deactivate()       the safe stop sequence: drive disabled, nodes stopped

What the devices *report* (drive state, applied voltage, EMCY, bus trouble) reaches the loop
through a :class:`SystemObserver` and :attr:`SystemInterface.fault`; the loop's safety checks
decide what to do with it. A profile is one module under ``rig.drivers.profiles`` defining
``System`` (see :mod:`rig.drivers.profiles`), so a new device needs no change to the loop.
"""
from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import can
import numpy as np

from rig.drivers.bus import bus_error_text
from rig.drivers.can_errors import decode_message
from rig.drivers.inproc import receive_queue_of

CAN_ERROR_EVENTS_PER_KIND = 20   # log this many error-frame events per kind, count the rest


class HardwareFault(Exception):
    """Something the hardware reported or failed to do that ends the run (one-line reason)."""

    def __init__(self, reason: str, exit_code: int = 1) -> None:
        super().__init__(reason)
        self.reason, self.exit_code = reason, exit_code


@dataclass(slots=True)
class Sample:
    """The encoder sample of one tick. One instance per system, updated in place (1 kHz path)."""

    tick: int = -1
    counts: int = 0
    angle: float = math.nan      # rad, counts × resolution, signed around the zero position
    received: bool = False       # an answer to this tick's trigger arrived in time
    valid: bool = False          # received, and the encoder flags the position valid
    timestamp: float = 0.0       # reception time of the answer (bus timestamp), s
    late: int = 0                # answers to earlier ticks seen during this read (counted stale)
    sync_lateness: float = 0.0   # kernel SYNC: its reception − (first reception + k·T), s
    sync_time: float = 0.0       # kernel SYNC: its kernel receive timestamp (time.time() base), s
    sync_clock: float = 0.0      # kernel SYNC: time.perf_counter() when the rig received it, s


@dataclass(slots=True)
class DriveStatus:
    """The drive's last report. ``tick`` is the trigger it answers: the status sent at SYNC k
    reports what the drive applied during tick k−1 (the command written in tick k−1)."""

    tick: int = -1
    word: int = 0                # raw statusword as sent
    state: str = "unknown"       # decoded device state, e.g. "operation enabled"
    enabled: bool = False        # in the state where it drives the command
    fault: bool = False
    limiting: bool = False       # the drive reports its own limit active (applied ≠ command is expected)
    applied: float = math.nan    # what it applied, in command units (V; torque drives: V-equivalent)
    current: float = math.nan    # A, if reported


@dataclass
class FrameStats:
    """Per-bus frame bookkeeping that the system keeps and the run's summary shows."""

    stale_samples: int = 0         # encoder answers to an earlier trigger (late)
    unknown_frames: int = 0        # frames the rig has no use for (unknown id, extended id, remote)
    malformed_frames: int = 0      # known id, wrong length or reserved bits set
    error_frames: int = 0          # CAN error frames reported by the interface
    malformed_by_frame: dict[str, int] = field(default_factory=dict)   # frame name → count
    unknown_by_kind: dict[str, int] = field(default_factory=dict)      # "id 0x123", ... → count
    can_errors: dict[str, int] = field(default_factory=dict)           # error-frame kind → count


@dataclass(frozen=True)
class SystemTiming:
    """What a system needs to know of the loop's timing (no control, no sessions)."""

    period: float                 # s per tick
    lockstep: bool                # simulated clock: wait as long as it takes (lockstep_timeout)
    answer_timeout: float         # s after the trigger to wait for the encoder answer
    startup_timeout: float        # s for boot-up and enable at bring-up
    kernel_sync: bool = False     # SYNC sent by the kernel (SocketCAN BCM); read() waits for its reception
    n_ticks: int = 0              # ticks in the run (preallocation)
    # an external bus (any --iface but the embedded simulated device): its devices count wall time,
    # so the master heartbeat goes out on wall time from the bus's own sender (WallHeartbeat), even
    # in lockstep; on the embedded device it is timed in ticks, so seeded fault runs repeat
    wall_heartbeat: bool = False


class SystemObserver(Protocol):
    """Where a system delivers what arrives asynchronously (the control loop implements it, storing
    into its recorder's columns)."""

    def on_truth(self, tick: int, angle: float) -> None: ...
    def on_drive_status(self, status: DriveStatus) -> None: ...
    def on_event(self, kind: str, **data: Any) -> None: ...


class SystemInterface(ABC):
    """One bus of devices behind the loop. Subclasses are the profiles."""

    #: the profile name (``--hardware NAME``)
    name: str = ""

    def __init__(self, bus: can.BusABC, timing: SystemTiming, observer: SystemObserver,
                 stats: FrameStats) -> None:
        self.bus, self.timing, self.observer, self.stats = bus, timing, observer, stats
        self.sample = Sample()
        self.drive = DriveStatus()
        #: a reported fault (EMCY, drive fault bit, bus-off) ending the run at the next tick
        self.fault: HardwareFault | None = None
        #: command units the drive takes, for the safety checks' messages ("V" or "V-equivalent")
        self.command_unit = "V"
        #: called between the slices of every bring-up wait: raises to abort it (a stop request)
        self.check_abort: Callable[[], None] = lambda: None

    def raise_fault(self, reason: str) -> None:
        """Record the first reported fault; the loop stops at the next tick boundary."""
        if self.fault is None:
            self.fault = HardwareFault(reason)

    @abstractmethod
    def configure(self) -> None:
        """Bring-up: find every node, configure it. Raises HardwareFault with a one-line reason."""

    @abstractmethod
    def activate(self) -> None:
        """Start the nodes and enable the drive (0 command)."""

    @abstractmethod
    def poll(self) -> None:
        """Handle every frame already received, without waiting."""

    @abstractmethod
    def read(self, k: int) -> Sample:
        """Trigger tick k's sample and wait for it (``timing.answer_timeout``)."""

    @abstractmethod
    def write(self, command: float) -> None:
        """Send tick k's command (V)."""

    @abstractmethod
    def finish(self) -> None:
        """After the last tick: collect the status/truth frames that answer it."""

    @abstractmethod
    def deactivate(self) -> tuple[bool, str]:
        """The safe stop sequence; (all sent, one-line account). Never raises."""

    def rebase(self) -> None:
        """A bring-up check (rig.control.direction) ran ticks of its own after ``activate``: forget
        which tick the next status and truth frames answer, so the loop's tick 0 starts afresh."""

    def describe(self) -> dict[str, Any]:
        """What the system found and configured at bring-up (for the session record)."""
        return {"profile": self.name}

    # -- bad frames: counted per kind, the first of each kind logged; never fatal but bus-off --
    def _tally(self, by_kind: dict[str, int], kind: str, event: str) -> None:
        n = by_kind.get(kind, 0) + 1
        by_kind[kind] = n
        if n == 1:
            self.observer.on_event(event, frame=kind)

    def _malformed(self, name: str) -> None:
        self.stats.malformed_frames += 1
        self._tally(self.stats.malformed_by_frame, name, "malformed_frame")

    def _odd_frame(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        if msg.is_error_frame:
            self._error_frame(msg)
            return
        if msg.is_remote_frame:
            kind = f"remote frame 0x{cob:03X}"
        elif msg.is_extended_id:
            kind = f"extended id 0x{cob:08X}"
        else:
            kind = f"id 0x{cob:03X}"
        self.stats.unknown_frames += 1
        self._tally(self.stats.unknown_by_kind, kind, "unknown_frame")

    def _error_frame(self, msg: can.Message) -> None:
        """A SocketCAN error frame: counted by kind, the first few of each kind logged; bus-off
        is a stop, since nothing gets through any more."""
        ev = decode_message(msg)
        counts = self.stats.can_errors
        self.stats.error_frames += 1
        first = any(counts.get(kind, 0) < CAN_ERROR_EVENTS_PER_KIND for kind in ev.kinds)
        for kind in ev.kinds:
            counts[kind] = counts.get(kind, 0) + 1
        if first:
            self.observer.on_event("can_error", kinds=list(ev.kinds), text=ev.text, severity=ev.severity)
        if ev.severity == "fatal":
            self.raise_fault(f"CAN controller error: {ev.text}")


class WallHeartbeat:
    """The master heartbeat sent by the bus itself every ``period`` s of wall time: python-can's
    ``send_periodic``, which is the kernel's broadcast manager on SocketCAN and python-can's own
    thread elsewhere. Neither a long ``recv`` in the loop's thread nor a lockstep run slower than
    real time can then delay it past a real device's heartbeat consumer (CiA 301 0x1016 counts
    wall time on every real device)."""

    def __init__(self, bus: can.BusABC, cob_id: int, period: float) -> None:
        self.bus, self.period = bus, period
        self.frame = can.Message(arbitration_id=cob_id, is_extended_id=False, data=bytearray(1))
        self.task: can.broadcastmanager.CyclicSendTaskABC | None = None

    def start(self, state: int) -> None:
        """Send ``state`` now and every period from here on (until :meth:`stop`)."""
        if self.task is not None:
            return
        self.frame.data[0] = state
        self.task = self.bus.send_periodic(self.frame, self.period, store_task=True)

    def stop(self) -> str | None:
        """Stop the periodic heartbeat (a stop sequence's stopped heartbeat follows it); the
        one-line failure, or None."""
        task, self.task = self.task, None
        if task is None:
            return None
        try:
            task.stop()
        except (can.CanError, OSError) as exc:
            return f"periodic master heartbeat not stopped ({bus_error_text(exc)})"
        return None


class KernelSync:
    """``loop.sync_source: kernel``, for every profile: the SYNC is sent by the bus itself (on
    SocketCAN the broadcast manager, BCM, in the kernel, via python-can's ``send_periodic``) as
    the whole counter sequence 1..overflow, one frame per period, over and over; the loop paces
    itself on the SYNC it receives (the profile's kernel filters let its own SYNC in).

    A SYNC that arrives while the profile is busy with something else (the encoder wait, the
    between-ticks poll) is kept as *pending*: it starts the next tick, so a loop that fell behind
    takes the SYNCs in order, each with its own answers. ``stamps`` holds each tick's SYNC kernel
    receive time (the summary's period jitter as seen on the bus).
    """

    LOST_PERIODS = 20          # after the first tick: this many periods without a SYNC is a stop

    def __init__(self, bus: can.BusABC, cob_id: int, overflow: int, timing: SystemTiming) -> None:
        self.bus, self.cob_id, self.overflow, self.timing = bus, cob_id, overflow, timing
        self.task: can.broadcastmanager.CyclicSendTaskABC | None = None
        self.pending: can.Message | None = None
        self.first = math.nan
        self.stamps = np.full(timing.n_ticks, np.nan)

    def start(self) -> None:
        frames = [can.Message(arbitration_id=self.cob_id, is_extended_id=False, data=[c])
                  for c in range(1, self.overflow + 1)]
        self.task = self.bus.send_periodic(frames, self.timing.period, store_task=True)

    def stop(self) -> str | None:
        """Stop the producer (first thing in a stop sequence: a lost disable then trips the drive's
        watchdog); the one-line failure, or None."""
        task, self.task = self.task, None
        if task is None:
            return None
        try:
            task.stop()
        except (can.CanError, OSError) as exc:
            return f"kernel SYNC not stopped ({bus_error_text(exc)})"
        return None

    def is_sync(self, msg: can.Message) -> bool:
        return msg.arbitration_id == self.cob_id and not (msg.is_error_frame or msg.is_remote_frame
                                                          or msg.is_extended_id) and len(msg.data) == 1

    def poll(self, leftover: Callable[[can.Message], None]) -> None:
        """Handle what is queued up to the next SYNC (kept pending: it starts the next tick)."""
        recv = self.bus.recv
        while self.pending is None:
            msg = recv(0.0)
            if msg is None:
                return
            if self.is_sync(msg):
                self.pending = msg
            else:
                leftover(msg)

    def wait(self, k: int, s: Sample, leftover: Callable[[can.Message], None]) -> int:
        """Tick k starts at the kernel's next SYNC (the pending one, else the next received); fills
        ``s``'s sync_clock/sync_time/sync_lateness and returns the SYNC's counter."""
        recv, clock, timing = self.bus.recv, time.perf_counter, self.timing
        deadline = clock() + (timing.startup_timeout if k == 0 else self.LOST_PERIODS * timing.period)
        msg, self.pending = self.pending, None
        while msg is None:
            remaining = deadline - clock()
            msg = recv(remaining) if remaining > 0.0 else None
            if msg is None:
                raise HardwareFault(f"kernel SYNC not received for "
                                    f"{timing.startup_timeout if k == 0 else self.LOST_PERIODS} "
                                    f"{'s' if k == 0 else 'periods'}: is the interface a SocketCAN one, and up?")
            if not self.is_sync(msg):
                leftover(msg)
                msg = None
        s.sync_clock = clock()
        t = s.sync_time = msg.timestamp
        if k == 0:
            self.first = t
        s.sync_lateness = t - (self.first + k * timing.period)
        if k < len(self.stamps):
            self.stamps[k] = t
        return msg.data[0]


class SyncedSystem(SystemInterface):
    """The frame bookkeeping of a bus where every SYNC brings one encoder answer, one drive status
    and (from the simulator) one truth frame after the encoder answer: what the shipped profiles
    share, so a profile module holds only what its devices do differently.

    A subclass sets, before the first frame: ``_enc_id`` (the encoder answer's COB-ID),
    ``_dispatch`` (COB-ID → (name for the malformed-frame count, data length, handler(data,
    timestamp))) and ``_truth_unpack`` (the truth frame's decoder, angle first); and implements
    :meth:`_late_position`, and ``kernel_sync`` (a :class:`KernelSync` or None). It keeps ``status_seen`` and ``_status_tick`` current and
    sets ``_truth_tick`` to the tick whose encoder answer it took.
    """

    # annotations only: a class attribute shadowed by an instance one keeps CPython 3.11 from
    # specialising the per-tick attribute loads
    _enc_id: int
    _dispatch: dict[int, tuple[str, int, Callable[[bytes, float], None]]]
    _truth_unpack: Callable[[bytes], tuple]
    kernel_sync: KernelSync | None

    def __init__(self, bus: can.BusABC, timing: SystemTiming, observer: SystemObserver,
                 stats: FrameStats) -> None:
        super().__init__(bus, timing, observer, stats)
        self._enc_id = -1
        self._dispatch = {}
        self._truth_tick = -1            # tick of the encoder answer the next sim_truth frame belongs to
        self._status_tick = -1           # tick of the SYNC the next drive status answers
        self.status_seen = -1            # tick of the last drive status received
        # the in-process wire's receive buffer (what recv(0.0) pops, taken without a call); None: recv
        self._rx_queue = receive_queue_of(bus)

    def rebase(self) -> None:
        self._truth_tick = self._status_tick = self.status_seen = -1

    def stop_sync_producer(self) -> list[str]:
        """The first step of every profile's deactivate: stop the kernel's SYNC producer (if it runs)
        before the drive is shut down, so a lost shutdown frame then trips the drive's consumer.
        Returns the problems met (empty: stopped, or nothing to stop)."""
        if self.kernel_sync is None:
            return []
        problem = self.kernel_sync.stop()
        return [problem] if problem else []

    def poll(self) -> None:
        """Every frame already received, without waiting: each as :meth:`_leftover` would take it.

        The drive status and truth frames of every tick go the direct way (:meth:`_handle_other`,
        inline: this runs every tick); anything else (an encoder answer now late, odd frames)
        through :meth:`_leftover`. Kernel SYNC: up to the next SYNC (:meth:`KernelSync.poll`)."""
        if self.kernel_sync is not None:
            self.kernel_sync.poll(self._leftover)
            return
        q, recv, dispatch = self._rx_queue, self.bus.recv, self._dispatch
        while True:
            if q:
                msg = q.popleft()
            elif q is None:
                msg = recv(0.0)
                if msg is None:
                    return
            else:
                return                   # the wire's queue is empty: recv(0.0) would give None
            entry = dispatch.get(msg.arbitration_id)
            if entry is not None and not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
                name, dlc, handler = entry
                data = msg.data
                if len(data) != dlc:
                    self._malformed(name)
                else:
                    handler(data, msg.timestamp)
            else:
                self._leftover(msg)

    def _stale(self) -> None:
        """An encoder answer to an earlier SYNC: counted, and the truth frame after it belongs to no tick."""
        self.stats.stale_samples += 1
        self._truth_tick = -1

    def _late_position(self, msg: can.Message) -> bool:
        """An encoder answer outside a tick's wait: True if it is a well-formed one (counted
        stale); a malformed one is counted as such here and gives False."""
        raise NotImplementedError

    def finish(self) -> None:
        """The device sends the drive status last, so in lockstep wait for the last tick's
        (another process may be slow); then take whatever else is queued."""
        if self.timing.lockstep:
            self._await_status()
        self.poll()

    def _await_status(self) -> None:
        clock, recv = time.perf_counter, self.bus.recv
        deadline = clock() + self.timing.answer_timeout
        while self.status_seen != self._status_tick:
            remaining = deadline - clock()
            msg = recv(remaining) if remaining > 0.0 else None
            if msg is None:
                break
            self._leftover(msg)

    def _on_truth(self, data: bytes, ts: float) -> None:
        # the simulator sends its truth right after the encoder answer it belongs to
        tick, self._truth_tick = self._truth_tick, -1
        if tick >= 0:
            unpack, on_truth = self._truth_unpack, self.observer.on_truth   # (locals: see rig_nodes' read)
            on_truth(tick, unpack(data)[0])

    def _handle_other(self, msg: can.Message) -> None:
        entry = self._dispatch.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self._odd_frame(msg)
            return
        name, dlc, handler = entry
        if len(msg.data) != dlc:
            self._malformed(name)
            return
        handler(msg.data, msg.timestamp)

    def _leftover(self, msg: can.Message) -> None:
        """A frame outside a tick's wait: an encoder sample then is late, the rest is handled."""
        if msg.arbitration_id != self._enc_id:
            self._handle_other(msg)
        elif msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self._odd_frame(msg)
        elif self._late_position(msg):
            self._stale()
