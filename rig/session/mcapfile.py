"""MCAP plumbing shared by the session writer, the python-can plugin and the readers.

Writing (``McapFile``): the header, schemas and channels up front, then chunks of one
*group* of channels each (frames, ticks, events: a reader that wants the ticks need not
decompress the frames), zstd, a CRC of every chunk and of the whole data section, and a
summary (schemas, channels, statistics, chunk/metadata/attachment indexes) with its CRC.
No per-message index: ``message_index_offsets`` is empty, which the spec defines as "no
message indexing" (readers then scan the chunks); 16 uncompressed bytes per message would
be a third of the file.

Reading (``scan``): the file in memory, record by record, stopping cleanly at a tear. It
checks what can be checked and reports each problem with its byte offset: bad magic,
unknown opcodes (a chunk whose opcode byte flipped would otherwise be skipped silently),
chunk CRCs, the data-section CRC, the summary CRC, the chunk index and statistics against
what the data section holds. Data after the first problem is not used.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import IO, Callable

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, ChunkIndex, DataEnd, Footer, Header, Metadata,
                          MetadataIndex, Schema, Statistics, SummaryOffset)

CHUNK_SIZE = 4 * 1024 * 1024   # uncompressed bytes per chunk (zstd finds the 2 Hz reference's repeats)
ZSTD_LEVEL = 3                  # frames: higher levels are slower and no smaller here
GROUP_LEVELS = {"ticks": 9}     # float64 state: level 9 is ~10 % smaller, ~0.1 s per 60 s session
# Real clock: the writer has a minute of mostly idle CPU per minute of session, and wall-clock
# stamps, jitter and noisy state compress far worse than lockstep's k*T (docs/benchmarks.md,
# session size). zstd's optimal parser (btopt) for both groups, with explicit parameters: a
# streaming compressor does not know the chunk's size and would take a level's large-input
# parameters, which for these ~0.3 MB chunks are worse. Frames: a short search (15-18 % smaller
# than level 3, within 3 % of level 19 at a fifth of its CPU); ticks: zstd's level-15
# parameters for inputs up to 256 KiB. On a recorded 60 s real-time foh session
# (benchmarks/session_rewrite.py) 9.58 -> 7.45 MB with 2 s chunks; ~3.5 s more writer CPU per 60 s.
REALTIME_GROUP_LEVELS: dict[str, int | dict[str, int]] = {
    "frames": {"strategy": zstandard.STRATEGY_BTOPT, "window_log": 20, "hash_log": 17, "chain_log": 17,
               "search_log": 3, "min_match": 4, "target_length": 32},
    "ticks": {"strategy": zstandard.STRATEGY_BTOPT, "window_log": 18, "hash_log": 19, "chain_log": 18,
              "search_log": 6, "min_match": 3, "target_length": 128}}



def group_levels(real: bool) -> dict[str, int | dict[str, int]]:
    """The zstd level (or parameters) per channel group of a session: harder for the real clock."""
    return REALTIME_GROUP_LEVELS if real else GROUP_LEVELS


MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")            # record opcode, body length
_MSG = struct.Struct("<HIQQ")           # message: channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQI")         # chunk: start, end, uncompressed size, uncompressed crc
_FOOTER = struct.Struct("<BQQQI")       # opcode, length, summary start, summary offset start, crc
RECORD_LIMIT = 1 << 31                  # a longer record is damage, not data
KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
# what a damaged record can raise while being parsed
_BAD = (McapError, EOFError, struct.error, zstandard.ZstdError, ValueError, UnicodeDecodeError, MemoryError,
        OverflowError, IndexError, KeyError)


def compressor(spec: int | dict[str, int]) -> zstandard.ZstdCompressor:
    """A zstd compressor for a level, or for explicit compression parameters (a dict)."""
    if isinstance(spec, int):
        return zstandard.ZstdCompressor(level=spec)
    return zstandard.ZstdCompressor(compression_params=zstandard.ZstdCompressionParameters(**spec))


def library_id() -> str:
    from importlib import metadata as importlib_metadata    # here: a reader need not import it (~15 ms)
    try:
        version = importlib_metadata.version("rig")
    except importlib_metadata.PackageNotFoundError:
        version = "source"
    return f"rig/{version} mcap-python/{importlib_metadata.version('mcap')}"


@dataclass
class _Open:
    """A chunk being filled: message records of one group, compressed as they come.

    Streaming (one zstd frame per chunk, fed batch by batch) spreads the compression over the
    run, in the writer process's own time; closing a chunk then compresses only its last block.
    Compressing the whole chunk at its close put up to 4 MiB at level 9 into the close of every
    session: ~70 ms of a 20 s lockstep run's 0.4 s. The frame header then has no content size;
    the chunk record's uncompressed size is what readers decompress to (the spec's rule; mcap's
    own readers and ours pass it)."""
    z: "zstandard.ZstdCompressionObj"
    size: int = 0                       # uncompressed bytes so far
    crc: int = 0                        # their CRC-32, kept as they come
    parts: list = field(default_factory=list)   # the compressed bytes so far
    start: int = 0
    end: int = 0


class McapFile:
    """An MCAP writer with one open chunk per channel group, a data-section CRC and a summary."""

    def __init__(self, stream: IO[bytes], profile: str, chunk_size: int = CHUNK_SIZE,
                 level: int = ZSTD_LEVEL, group_levels: dict[str, int | dict[str, int]] | None = None) -> None:
        self.stream, self.chunk_size = stream, chunk_size
        self._level = level
        self._levels = GROUP_LEVELS if group_levels is None else group_levels
        # one compressor per group: a compressor drives one streaming frame at a time
        self._zstd: dict[str, zstandard.ZstdCompressor] = {}
        self._crc = 0
        self.pos = 0
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._open: dict[str, _Open] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self.counts: dict[int, int] = {}
        self.message_count = 0
        self.t_first: int | None = None
        self.t_last = 0
        self._finished = False
        self._write(MAGIC)
        self._record(Header(profile=profile, library=library_id()))

    def _write(self, data: bytes) -> None:
        self.stream.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self.pos += len(data)

    def _record(self, record) -> int:
        b = RecordBuilder()
        record.write(b)
        offset = self.pos
        self._write(b.end())
        return offset

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self.schemas) + 1
        self.schemas[sid] = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._record(self.schemas[sid])
        return sid

    def add_channel(self, topic: str, message_encoding: str, schema_id: int,
                    metadata: dict[str, str] | None = None) -> int:
        cid = len(self.channels) + 1
        self.channels[cid] = Channel(id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                                     metadata=metadata or {})
        self._record(self.channels[cid])
        self.counts[cid] = 0
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=self.pos - offset, name=name))

    def add_attachment(self, log_time: int, create_time: int, name: str, media_type: str, data: bytes) -> None:
        offset = self._record(Attachment(log_time=log_time, create_time=create_time, name=name,
                                         media_type=media_type, data=data))
        self._attachment_indexes.append(AttachmentIndex(offset=offset, length=self.pos - offset, log_time=log_time,
                                                        create_time=create_time, data_size=len(data), name=name,
                                                        media_type=media_type))

    def add_records(self, group: str, records: bytes, counts: dict[int, int], t_min: int, t_max: int) -> None:
        """Append already-built message records (``counts``: messages per channel) to ``group``'s chunk."""
        if not records:
            return
        c = self._open.get(group)
        if c is None:
            c = self._open[group] = self._new_chunk(group, t_min, t_max)
        else:
            c.start, c.end = min(c.start, t_min), max(c.end, t_max)
        c.size += len(records)
        c.crc = zlib.crc32(records, c.crc)
        part = c.z.compress(records)
        if part:
            c.parts.append(part)
        for ch, n in counts.items():
            self.counts[ch] += n
            self.message_count += n
        self.t_first = t_min if self.t_first is None else min(self.t_first, t_min)
        self.t_last = max(self.t_last, t_max)
        if c.size >= self.chunk_size:
            self._close_chunk(group)

    def _new_chunk(self, group: str, t_min: int, t_max: int) -> _Open:
        z = self._zstd.get(group)
        if z is None:
            z = self._zstd[group] = compressor(self._levels.get(group, self._level))
        return _Open(z=z.compressobj(), start=t_min, end=t_max)

    def _close_chunk(self, group: str) -> None:
        c = self._open.pop(group, None)
        if c is None:
            return
        c.parts.append(c.z.flush())
        data = b"".join(c.parts)
        offset = self.pos
        body = _CHUNK.pack(c.start, c.end, c.size, c.crc) + struct.pack("<I4sQ", 4, b"zstd", len(data))
        self._write(_HEAD.pack(Opcode.CHUNK, len(body) + len(data)) + body)
        self._write(data)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=c.start, message_end_time=c.end, chunk_start_offset=offset,
            chunk_length=self.pos - offset, message_index_offsets={}, message_index_length=0,
            compression="zstd", compressed_size=len(data), uncompressed_size=c.size))

    def flush(self) -> None:
        """Close every open chunk and push the bytes to the OS (what a crash would lose)."""
        for g in list(self._open):
            self._close_chunk(g)
        self.stream.flush()

    def finish(self) -> None:
        if self._finished:
            return
        self._finished = True
        for g in list(self._open):
            self._close_chunk(g)
        self._record(DataEnd(data_section_crc=self._crc))
        summary_start = self.pos
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list) -> None:
            if not records:
                return
            start = b.count
            for r in records:
                r.write(b)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=b.count - start))
        group(Opcode.SCHEMA, list(self.schemas.values()))
        group(Opcode.CHANNEL, list(self.channels.values()))
        group(Opcode.STATISTICS, [Statistics(
            message_count=self.message_count, schema_count=len(self.schemas), channel_count=len(self.channels),
            attachment_count=len(self._attachment_indexes), metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes), message_start_time=self.t_first or 0,
            message_end_time=self.t_last, channel_message_counts=dict(self.counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start),
                         zlib.crc32(summary))
        self._write(summary)
        self._record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc))
        self._write(MAGIC)
        self.stream.flush()


# -- reading --

@dataclass
class Block:
    """A chunk's decompressed records (or one message record outside a chunk), in file order."""
    offset: int                     # where its record starts in the file
    data: bytes | memoryview
    first_channel: int              # channel of its first message (0: unknown)


@dataclass
class Scan:
    """Everything of an MCAP file up to its end, its tear or its first damage, in file order."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, Attachment] = field(default_factory=dict)
    blocks: list[Block] = field(default_factory=list)
    complete: bool = False          # the footer and closing magic were reached, nothing damaged
    tear: str | None = None         # the file ends early: where and how
    damage: list[str] = field(default_factory=list)   # each problem found, with its byte offset
    good_bytes: int = 0             # data before this offset is trusted
    file_size: int = 0
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    chunk_offsets: list[tuple[int, ...]] = field(default_factory=list)  # (offset, length, start, end, size)
    not_mcap: str | None = None     # set when the file is not MCAP at all
    data_crc_checked: bool = False
    skipped_chunks: int = 0
    # the data-section CRC fails but no record is found damaged: the damage is in a record without a
    # CRC of its own (schema, channel, metadata); a reader that can check those may trust the chunks
    unplaced_crc_damage: bool = False

    def topic(self, channel_id: int) -> str:
        ch = self.channels.get(channel_id)
        return ch.topic if ch is not None else ""

    def fail(self, offset: int, what: str) -> None:
        """Record damage at ``offset``; data from there on is not used."""
        self.damage.append(f"byte {offset}: {what}")
        self.good_bytes = min(self.good_bytes, offset)

    @property
    def damaged(self) -> bool:
        return bool(self.damage)

    def state(self) -> str:
        """One line: complete, torn where, or damaged where."""
        if self.damage:
            more = f" (+{len(self.damage) - 1} more)" if len(self.damage) > 1 else ""
            return f"damaged: {self.damage[0]}{more}; data read up to byte {self.good_bytes}"
        if self.tear:
            return f"torn: {self.tear}; data read up to byte {self.good_bytes}"
        return "complete"


def _stream(body: bytes | memoryview) -> ReadDataStream:
    import io
    return ReadDataStream(io.BytesIO(bytes(body)))


def _decompress(body: memoryview) -> tuple[bytes, int]:
    """A chunk's records, checked against its CRC (when it has one); also its compressed length."""
    _, _, size, crc = _CHUNK.unpack_from(body, 0)
    off = _CHUNK.size
    (clen,) = struct.unpack_from("<I", body, off)
    compression = bytes(body[off + 4:off + 4 + clen]).decode()
    off += 4 + clen
    (dlen,) = struct.unpack_from("<Q", body, off)
    data = body[off + 8:off + 8 + dlen]
    if len(data) != dlen or off + 8 + dlen != len(body):
        raise ValueError("chunk length fields disagree")
    if size > RECORD_LIMIT:
        raise ValueError(f"chunk claims {size} uncompressed bytes")
    if compression == "zstd":
        buf = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    elif compression == "":
        buf = bytes(data)
    else:
        raise ValueError(f"unsupported chunk compression {compression!r}")
    if len(buf) != size:
        raise ValueError("chunk decompresses to the wrong size")
    if crc and zlib.crc32(buf) != crc:
        raise ValueError("chunk CRC mismatch")
    return buf, dlen


def _peek_channel(body: memoryview) -> int:
    """The channel of a chunk's first message, decompressing only its first block."""
    off = _CHUNK.size
    (clen,) = struct.unpack_from("<I", body, off)
    compression = bytes(body[off + 4:off + 4 + clen])
    off += 4 + clen + 8
    if compression == b"":
        head = bytes(body[off:off + 11])
    elif compression == b"zstd":
        d = zstandard.ZstdDecompressor().decompressobj()
        head = b""
        step = 4096
        while len(head) < 11 and off < len(body):
            head += d.decompress(bytes(body[off:off + step]))
            off += step
    else:
        return 0
    if len(head) < 11 or head[0] != Opcode.MESSAGE:
        return 0
    return struct.unpack_from("<H", head, 9)[0]


def _data_crc(buf: memoryview) -> tuple[bool | None, str]:
    """Checks the data-section CRC through the footer; None if the file carries none."""
    n = len(buf)
    if n < len(MAGIC) + _FOOTER.size + len(MAGIC) or bytes(buf[n - 8:]) != MAGIC:
        return None, ""
    op, length, summary_start, _, _ = _FOOTER.unpack_from(buf, n - 8 - _FOOTER.size)
    if op != Opcode.FOOTER or length != 20:
        return None, ""
    end = summary_start if summary_start else n - 8 - _FOOTER.size
    de = end - 13
    if de < 8 or de + 13 > n:
        return None, ""
    op, length, crc = struct.unpack_from("<BQI", buf, de)
    if op != Opcode.DATA_END or length != 4:
        return None, ""
    if crc == 0:
        return None, ""
    actual = zlib.crc32(buf[:de])
    return actual == crc, f"data section CRC 0x{actual:08X}, DataEnd says 0x{crc:08X} (bytes 0–{de})"


def scan(source: str | IO[bytes] | bytes, wanted: Callable[[Channel | None], bool] | None = None) -> Scan:
    """Read an MCAP file: its records up to the end, a tear or the first damage (see module doc).

    ``wanted(channel)``: whether the blocks of a chunk whose first message is on that channel
    are kept (None: all). An unwanted chunk is not decompressed when the data-section CRC
    vouches for it; otherwise it is, to check its CRC.
    """
    if isinstance(source, (bytes, bytearray)):
        raw = bytes(source)
    elif isinstance(source, str) or hasattr(source, "__fspath__"):
        with open(source, "rb") as f:
            raw = f.read()
    else:
        raw = source.read()
    buf = memoryview(raw)
    res = Scan(file_size=len(raw))
    res.good_bytes = len(raw)
    if bytes(buf[:8]) != MAGIC:
        res.not_mcap = ("empty file" if not raw else "not an MCAP file (it does not start with the MCAP magic "
                        "bytes)")
        res.good_bytes = 0
        return res
    ok, why = _data_crc(buf)
    res.data_crc_checked = ok is True
    trust = ok is True
    pos, n = 8, len(raw)
    summary_start = None
    seen_data_end = False
    first = True
    while True:
        if pos + 9 > n:
            res.tear = f"file ends at byte {n} without a footer" + (" (inside a record header)" if pos < n else "")
            res.good_bytes = min(res.good_bytes, pos)
            break
        op, length = _HEAD.unpack_from(buf, pos)
        if op not in KNOWN_OPCODES:
            res.fail(pos, f"unknown record opcode 0x{op:02X} (a damaged record; MCAP has none such)")
            break
        if length > RECORD_LIMIT or pos + 9 + length > n:
            if pos + 9 + length > n and length <= RECORD_LIMIT and not res.damage:
                res.tear = f"record (opcode 0x{op:02X}) at byte {pos} cut off after {n - pos - 9} of {length} bytes"
                res.good_bytes = min(res.good_bytes, pos)
            else:
                res.fail(pos, f"record (opcode 0x{op:02X}) claims {length} bytes, the file has {n - pos - 9} left")
            break
        body = buf[pos + 9:pos + 9 + length]
        if first and op != Opcode.HEADER:
            res.fail(pos, "first record is not a header")
            break
        first = False
        try:
            if op == Opcode.CHUNK:
                if seen_data_end:
                    raise ValueError("chunk after the data end")
                res.chunk_offsets.append((pos, 9 + length) + _CHUNK.unpack_from(body, 0)[:3])
                grouped = wanted is not None and _grouped(res)
                ch = _peek_channel(body) if (trust and grouped) else 0
                if ch and not wanted(res.channels.get(ch)):
                    res.skipped_chunks += 1
                else:
                    data, _ = _decompress(body)
                    ch = _first_channel(data)
                    keep = not grouped or ch == 0 or wanted(res.channels.get(ch))
                    if keep and pos < res.good_bytes:
                        _inner_records(data, res, pos)
                        res.blocks.append(Block(pos, data, ch))
            elif op == Opcode.MESSAGE:
                if pos < res.good_bytes:
                    (ch,) = struct.unpack_from("<H", body, 0)
                    if wanted is None or wanted(res.channels.get(ch)):
                        res.blocks.append(Block(pos, bytes(buf[pos:pos + 9 + length]), ch))
            elif op == Opcode.SCHEMA:
                s = Schema.read(_stream(body))
                if summary_start is None:
                    res.schemas[s.id] = s
            elif op == Opcode.CHANNEL:
                c = Channel.read(_stream(body))
                if summary_start is None:
                    res.channels[c.id] = c
            elif op == Opcode.METADATA:
                m = Metadata.read(_stream(body))
                res.metadata[m.name] = dict(m.metadata)
            elif op == Opcode.ATTACHMENT:
                a = Attachment.read(_stream(body))
                (crc,) = struct.unpack_from("<I", body, len(body) - 4)
                if crc and zlib.crc32(body[:-4]) != crc:       # MCAP: the CRC of the fields before it
                    raise ValueError(f"attachment {a.name!r}: CRC mismatch")
                if a.name in res.attachments:
                    raise ValueError(f"attachment {a.name!r} twice")
                res.attachments[a.name] = a
            elif op == Opcode.DATA_END:
                seen_data_end = True
                summary_start = pos + 9 + length
            elif op == Opcode.STATISTICS:
                res.statistics = Statistics.read(_stream(body))
            elif op == Opcode.CHUNK_INDEX:
                res.chunk_indexes.append(ChunkIndex.read(_stream(body)))
            elif op == Opcode.HEADER and pos != 8:
                raise ValueError("a second header")
            elif op == Opcode.FOOTER:
                footer = Footer.read(_stream(body))
                end = pos + 9 + length
                if bytes(buf[end:end + 8]) != MAGIC or end + 8 != n:
                    res.fail(end, "footer not followed by the closing magic at the end of the file")
                    break
                if not seen_data_end:
                    res.fail(pos, "footer without a data end record")
                elif footer.summary_crc and footer.summary_start:
                    crc = zlib.crc32(buf[footer.summary_start:pos + 9 + 16])
                    if crc != footer.summary_crc:
                        res.fail(footer.summary_start, "summary CRC mismatch (summary section damaged)")
                        res.good_bytes = max(res.good_bytes, footer.summary_start)
                        res.statistics, res.chunk_indexes = None, []
                _check_summary(res, summary_start)
                res.complete = not res.damage
                break
        except _BAD as exc:
            res.fail(pos, f"record (opcode 0x{op:02X}) unreadable: {exc or type(exc).__name__}")
            if op in (Opcode.CHUNK, Opcode.MESSAGE):
                pos += 9 + length
                continue           # keep checking (the chunk index and sequences say more), use nothing after
            break
        pos += 9 + length
    if ok is False:
        # said last: the checks above name the damaged record where they can. If none does, the
        # damage is in a record outside the chunks (schemas, channels, metadata, attachments), which
        # carry no CRC of their own: nothing of the file can be trusted then.
        if res.damage:
            res.damage.append(f"data section CRC mismatch: {why}")
        else:
            res.fail(8, f"data section CRC mismatch: {why}, outside the chunks (schemas, channels, metadata or "
                        f"attachments damaged): nothing is used")
            res.unplaced_crc_damage = True
    return res


def _grouped(res: Scan) -> bool:
    """A format-2 rig file: each chunk holds one group of channels (frames, ticks or events)."""
    from rig.session import schema as S
    return any(m.get("format") == S.FORMAT and m.get("format_version") == "2" for m in res.metadata.values())


def _first_channel(data: bytes) -> int:
    if len(data) >= 11 and data[0] == Opcode.MESSAGE:
        return struct.unpack_from("<H", data, 9)[0]
    return 0


def _inner_records(data: bytes, res: Scan, offset: int) -> None:
    """Schemas and channels a chunk may hold (other writers put them there); checks its framing."""
    if fixed_stride(data):
        return
    pos, n = 0, len(data)
    while pos < n:
        if pos + 9 > n:
            raise ValueError("chunk ends inside a record header")
        op, length = _HEAD.unpack_from(data, pos)
        if pos + 9 + length > n:
            raise ValueError("record runs past the end of its chunk")
        if op == Opcode.CHANNEL:
            c = Channel.read(_stream(data[pos + 9:pos + 9 + length]))
            res.channels[c.id] = c
        elif op == Opcode.SCHEMA:
            s = Schema.read(_stream(data[pos + 9:pos + 9 + length]))
            res.schemas[s.id] = s
        elif op not in KNOWN_OPCODES:
            raise ValueError(f"unknown record opcode 0x{op:02X} inside the chunk")
        pos += 9 + length


def fixed_stride(data: bytes) -> int:
    """The common length of a block's message records (the fast path's layout), or 0 if they differ."""
    if len(data) < 9 or data[0] != Opcode.MESSAGE:
        return 0
    (length,) = struct.unpack_from("<Q", data, 1)
    stride = 9 + length
    if stride < 31 or len(data) % stride:
        return 0
    v = np.frombuffer(data, np.uint8).reshape(-1, stride)
    if not (v[:, 0] == Opcode.MESSAGE).all():
        return 0
    return stride if bool((np.frombuffer(v[:, 1:9].tobytes(), "<u8") == length).all()) else 0


def _check_summary(res: Scan, summary_start: int | None) -> None:
    """The chunk index against the chunks the data section holds."""
    if not res.chunk_indexes:
        return
    listed = {(ci.chunk_start_offset, ci.chunk_length) for ci in res.chunk_indexes}
    seen = {c[:2] for c in res.chunk_offsets}
    by_offset = {ci.chunk_start_offset: ci for ci in res.chunk_indexes}
    for off, length, start, end, size in res.chunk_offsets:
        ci = by_offset.get(off)
        if ci is not None and ci.chunk_length == length and (start, end, size) != (
                ci.message_start_time, ci.message_end_time, ci.uncompressed_size):
            res.fail(off, "chunk header (times or size) differs from its chunk index entry")
    for off, length in sorted(listed - seen):
        res.fail(off, f"the chunk index lists a chunk of {length} bytes here; the data section has none "
                      f"(chunk missing or damaged)")
    for off, length in sorted(seen - listed):
        res.fail(off, f"chunk of {length} bytes not in the chunk index (inserted or duplicated)")
