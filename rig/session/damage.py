"""Ways to damage a session file, for the property tests and ``tools/fuzz.py sessions``.

Each damage class takes the file's bytes, its chunk layout and a seeded RNG and returns the
damaged bytes. ``check`` reads a damaged file the way every command does and sorts the
outcome: *handled* (reported damaged, torn or not a session with one clear line; or read
data equal to the original's) or *mishandled* (a traceback, or a silent wrong result).
"""
from __future__ import annotations

import random
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rig.session.mcapfile import scan


@dataclass(frozen=True)
class Layout:
    size: int
    chunks: list[tuple[int, int]]        # (offset, length)
    data_end: int                        # offset of the DataEnd record


def layout(data: bytes) -> Layout:
    sc = scan(data)
    chunks = [(c[0], c[1]) for c in sc.chunk_offsets]
    summary = chunks[-1][0] + chunks[-1][1] if chunks else 8
    return Layout(len(data), chunks, summary)


def _flip(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    b = bytearray(data)
    i = rng.randrange(len(b))
    b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def _flip_opcode(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    off, _ = rng.choice(lay.chunks)
    b = bytearray(data)
    b[off] = rng.choice([v for v in range(256) if v != b[off]])
    return bytes(b)


def _truncate(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    return data[:rng.randrange(len(data))]


def _drop_chunk(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    off, n = rng.choice(lay.chunks)
    return data[:off] + data[off + n:]


def _duplicate_chunk(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    off, n = rng.choice(lay.chunks)
    return data[:off + n] + data[off:off + n] + data[off + n:]


def _swap_chunks(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    if len(lay.chunks) < 2:
        return _drop_chunk(data, lay, rng)
    i = rng.randrange(len(lay.chunks) - 1)
    (a, na), (b, nb) = lay.chunks[i], lay.chunks[i + 1]
    if a + na != b:
        return _drop_chunk(data, lay, rng)
    return data[:a] + data[b:b + nb] + data[a:a + na] + data[b + nb:]


def _zero_range(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    i = rng.randrange(len(data))
    n = rng.randrange(1, 4096)
    return data[:i] + bytes(min(n, len(data) - i)) + data[i + n:]


def _garbage_tail(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    cut = rng.randrange(len(data))
    return data[:cut] + rng.randbytes(rng.randrange(1, 2000))


def _chunk_length(data: bytes, lay: Layout, rng: random.Random) -> bytes:
    off, n = rng.choice(lay.chunks)
    b = bytearray(data)
    struct.pack_into("<Q", b, off + 1, rng.choice([0, n // 2, n * 2, 1 << 40, rng.randrange(1 << 63)]))
    return bytes(b)


def records(data: bytes) -> list[tuple[int, int, int]]:
    """The file's top-level MCAP records as (opcode, offset, length with the 9-byte head), in order."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op, n = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + n > len(data):
            break
        out.append((op, pos, 9 + n))
        pos += 9 + n
    return out


def record_flip(data: bytes, opcode: int, rng: random.Random) -> bytes:
    """One bit flipped in a random record of type ``opcode`` (head or body) of the file."""
    chosen = rng.choice([r for r in records(data) if r[0] == opcode])
    b = bytearray(data)
    i = chosen[1] + rng.randrange(chosen[2])
    b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


DAMAGE: dict[str, Callable[[bytes, Layout, random.Random], bytes]] = {
    "bit flip": _flip, "chunk opcode": _flip_opcode, "truncated": _truncate, "chunk removed": _drop_chunk,
    "chunk duplicated": _duplicate_chunk, "chunks swapped": _swap_chunks, "bytes zeroed": _zero_range,
    "garbage tail": _garbage_tail, "chunk length": _chunk_length,
}


def _prefix_equal(got: dict[str, np.ndarray], full: dict[str, np.ndarray]) -> bool:
    n = len(got["k"])
    return n <= len(full["k"]) and all(np.array_equal(got[c], full[c][:n], equal_nan=True) for c in got)


def check(path: Path, original) -> str:
    """``'handled: …'`` or ``'MISHANDLED: …'`` for one damaged file against the original Session
    (loaded with frames=True). Runs the readers behind report, replay and can.LogReader."""
    from rig.session.canio import McapReader
    from rig.session.reader import SessionError, load_session
    notes = []
    try:
        s = load_session(path, frames=True)
    except SessionError as exc:
        msg = str(exc)
        if "\n" in msg or not msg:
            return f"MISHANDLED: multi-line error {msg[:80]!r}"
        notes.append("refused")
    else:
        same_ticks = _prefix_equal(s.ticks, original.ticks)
        same_frames = s.frames == original.frames[:len(s.frames)]
        whole = s.n == original.n and len(s.frames) == len(original.frames)
        if not s.complete:
            if not s.tear:
                return "MISHANDLED: incomplete but no reason given"
            notes.append("reported")
        elif not (same_ticks and same_frames and whole):
            return "MISHANDLED: reads as complete but its data differ from the original"
        if not (same_ticks and same_frames):
            return "MISHANDLED: data read differ from the original's prefix"
    try:
        r = McapReader(str(path))
        msgs = []
        try:
            for m in r:
                msgs.append((not m.is_rx, m.arbitration_id, bytes(m.data)))
        except ValueError as exc:
            if "\n" in str(exc):
                return "MISHANDLED: plugin multi-line error"
            notes.append("plugin reported")
        else:
            want = [(f.tx, f.arbitration_id, f.data) for f in original.frames]
            if msgs != want:
                return "MISHANDLED: plugin read silently differs from the original"
        if msgs != [(f.tx, f.arbitration_id, f.data) for f in original.frames][:len(msgs)]:
            return "MISHANDLED: plugin frames before the report differ from the original"
    except ValueError as exc:
        if "\n" in str(exc):
            return "MISHANDLED: plugin multi-line error"
        notes.append("plugin refused")
    return "handled: " + ", ".join(notes or ["read equal"])


COMMANDS = (("report",), ("replay", "--sensing", "all"), ("replay", "--rerun"), ("replay", "--to", "virtual:fuzz",
                                                                                  "--speed", "0"))


def check_commands(path: Path, out_dir: Path) -> str:
    """Every command on one damaged file through rig's CLI entry: exit 0/1/2 and no traceback; a
    refusal is one line; a file that is not complete is said to be torn or damaged."""
    import contextlib
    import io
    from rig.cli import main
    from rig.session.reader import SessionError, load_session
    try:
        complete = load_session(path).complete
    except SessionError:
        complete = None                         # not a session: every command must refuse it
    for cmd in COMMANDS:
        args = [cmd[0], str(path), *cmd[1:]] + (["-o", str(out_dir), "--force"] if cmd[0] == "report" else [])
        out, err = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = main(args)
        except BaseException as exc:           # noqa: BLE001 - any escape is what this check reports
            return f"MISHANDLED: {' '.join(cmd)}: {type(exc).__name__}: {str(exc)[:80]}"
        text = out.getvalue() + err.getvalue()
        if code not in (0, 1, 2) or "Traceback" in text:
            return f"MISHANDLED: {' '.join(cmd)}: exit {code}"
        if code == 2 and err.getvalue().count("rig: error:") != 1:
            return f"MISHANDLED: {' '.join(cmd)}: refusal is not one line"
        if complete is None and code != 2 and "torn" not in text and "damaged" not in text:
            return f"MISHANDLED: {' '.join(cmd)}: a file that is not a session gave exit {code}"
        if complete is False and code != 2:
            said = text + ((out_dir / "report.md").read_text() if cmd[0] == "report" else "")
            if "torn" not in said and "damaged" not in said:
                return f"MISHANDLED: {' '.join(cmd)}: an incomplete file not said to be torn or damaged"
    return "handled"
