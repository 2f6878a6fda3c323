"""The memory a rig process shares with its session writer process: what the loop logs.

One block holds the counters, the frame ring (schema.FRAME_RECORD slots) and the event ring
(length-prefixed: times, then JSON); a second holds the tick columns (records.TickRecords stores into
them directly). The rig's loop thread only stores into them and advances a head counter; the
writer process polls them, copies what is new and advances the tail counters. So the rig
process has no logging thread, takes no lock and makes no system call per frame or tick.

The memory is anonymous (memfd, else an unlinked temporary file) and reaches the writer
process as an inherited descriptor: it has no name in /dev/shm, so nothing leaks whichever
process dies, and the kernel frees it when the last mapping goes. A process that dies leaves
the memory readable by the other one (that is how a SIGKILLed rig still gets its file).

Ordering: each record is stored before its head counter (one 8-byte store); a reader reads
the counters first. CPython runs the stores in program order, and x86-64 keeps store order
across cores (total store order). A weakly ordered CPU (ARM) promises no such order between
two plain stores; rig is measured on x86-64 only.
"""
from __future__ import annotations

import json
import mmap
import os
import struct
import tempfile
from dataclasses import dataclass

import numpy as np

from rig.control.records import TICK_FIELDS
from rig.session import schema as S

# the counters (int64 each): who writes them
FRAME_HEAD = 0      # rig: frames stored so far
FRAME_TAIL = 1      # writer: frames taken so far
EVENT_HEAD = 2      # rig: event bytes stored so far
EVENT_TAIL = 3      # writer: event bytes taken so far
TICKS = 4           # rig: ticks completed (row k is stored once TICKS > k)
ROWS_FINAL = 5      # rig, at close(): the run's tick count (-1 until then)
DROPPED = 6         # rig: frames dropped on a full ring (real clock)
EVENTS_DROPPED = 7  # rig: events dropped on a full event ring (real clock)
ROWS_TAKEN = 8      # writer: tick rows taken so far
HEADER_BYTES = 128
TICK_LAG = 5            # rows this many ticks behind the loop are final (their status/truth frames are in)
EVENT_BYTES = 1 << 20   # the event ring: events are rare (thousands per second only under faults)
_LEN = struct.Struct("<I")
EVENT_PREFIX = _LEN.size    # an event record: its payload's length, then the payload:
_TIMES = struct.Struct("<dd")   # wall clock and loop time (binary: exact, and cheaper than JSON floats),
pack_event_len = _LEN.pack_into #   then [kind, data] as JSON text (data, not code)
pack_event_times = _TIMES.pack


def unpack_event(payload: bytes) -> tuple[float, float, str, dict]:
    wall, t = _TIMES.unpack_from(payload)
    kind, data = json.loads(payload[_TIMES.size:])
    return wall, t, kind, data


def anonymous_fd(name: str, size: int) -> int:
    """A descriptor of ``size`` zeroed bytes of memory with no name anywhere (nothing to clean up)."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create(name)
    else:                                       # no memfd: an unlinked temporary file
        base = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, path = tempfile.mkstemp(prefix=name, dir=base)
        os.unlink(path)
    try:
        os.ftruncate(fd, max(size, 1))
    except OSError:
        os.close(fd)
        raise
    return fd


def map_fd(fd: int, size: int) -> mmap.mmap:
    return mmap.mmap(fd, max(size, 1))


@dataclass(frozen=True)
class Layout:
    """Where things are: the block of counters and rings, and the tick columns' block."""
    ring_frames: int
    capacity: int                       # tick rows
    event_bytes: int = EVENT_BYTES

    @property
    def ring_offset(self) -> int:
        return HEADER_BYTES

    @property
    def ring_bytes(self) -> int:
        return self.ring_frames * S.FRAME_RECORD.size

    @property
    def event_offset(self) -> int:
        return HEADER_BYTES + self.ring_bytes

    @property
    def block_bytes(self) -> int:
        return self.event_offset + self.event_bytes

    def column_offsets(self) -> dict[str, int]:
        out, at = {}, 0
        for name, dtype in TICK_FIELDS.items():
            out[name] = at
            at += -(-self.capacity * np.dtype(dtype).itemsize // 8) * 8     # 8-byte aligned columns
        return out

    @property
    def ticks_bytes(self) -> int:
        return sum(-(-self.capacity * np.dtype(d).itemsize // 8) * 8 for d in TICK_FIELDS.values())

    def columns(self, buf: mmap.mmap) -> dict[str, np.ndarray]:
        return {name: np.frombuffer(buf, dtype=TICK_FIELDS[name], count=self.capacity, offset=off)
                for name, off in self.column_offsets().items()}


def counters(block: mmap.mmap) -> memoryview:
    return memoryview(block)[:HEADER_BYTES].cast("q")


def put_bytes(ring: memoryview, pos: int, data: bytes) -> None:
    """Store ``data`` at byte counter ``pos`` of a ring, in two pieces where it wraps."""
    size = len(ring)
    at = pos % size
    first = min(len(data), size - at)
    ring[at:at + first] = data[:first]
    if first < len(data):
        ring[:len(data) - first] = data[first:]


def get_bytes(ring: memoryview, pos: int, n: int) -> bytes:
    size = len(ring)
    at = pos % size
    first = min(n, size - at)
    out = bytes(ring[at:at + first])
    return out + bytes(ring[:n - first]) if first < n else out


def event_record(payload: bytes) -> bytes:
    return _LEN.pack(len(payload)) + payload


def split_events(data: bytes) -> list[bytes]:
    """The payloads of consecutive length-prefixed event records."""
    out, at = [], 0
    while at < len(data):
        (n,) = _LEN.unpack_from(data, at)
        out.append(data[at + 4:at + 4 + n])
        at += 4 + n
    return out
