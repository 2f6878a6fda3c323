"""MCAP plumbing shared by the session writer, the python-can plugin and the readers.

Writing: the mcap library's Writer, zstd chunks, the session channels registered up front.
Reading: a sequential scan of the records (the library's record classes for channels,
metadata and attachments; chunks split with struct, ~10x faster than the library's
per-record reader) that stops cleanly at a tear, so a file whose writer was killed still
yields every complete chunk before the damage. (A torn file has no footer or summary, so
the library's seeking reader cannot open it.)
"""
from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from importlib import metadata as importlib_metadata
from typing import IO, Iterator

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Metadata
from mcap.writer import CompressionType, Writer

from . import schema as S

CHUNK_SIZE = 64 * 1024      # uncompressed bytes (~330 frames: closing one holds the GIL ~0.3 ms); also every flush interval


def library_id() -> str:
    try:
        version = importlib_metadata.version("rig")
    except importlib_metadata.PackageNotFoundError:
        version = "source"
    return f"rig/{version} mcap-python/{importlib_metadata.version('mcap')}"


def open_writer(stream: IO[bytes], chunk_size: int = CHUNK_SIZE) -> tuple[Writer, dict[str, int]]:
    """Start an MCAP writer on ``stream`` with the session schemas and channels; topic → channel id."""
    writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    writer.start(profile=S.PROFILE, library=library_id())
    schema_ids = {name: writer.register_schema(name, "jsonschema", S.schema_bytes(name)) for name in S.SCHEMAS}
    channels = {topic: writer.register_channel(topic, "json", schema_ids[name])
                for topic, name in S.TOPIC_SCHEMAS.items()}
    return writer, channels


# what a damaged or truncated tail can raise while being parsed
_TEAR_ERRORS = (McapError, EOFError, struct.error, zstandard.ZstdError, ValueError, UnicodeDecodeError,
                MemoryError, OverflowError)

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")            # record opcode, body length
_MSG = struct.Struct("<HIQQ")           # message: channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQI")         # chunk: start, end, uncompressed size, uncompressed crc
RECORD_LIMIT = 1 << 30                  # a longer record is damage, not data


@dataclass
class Scan:
    """Everything of an MCAP file up to its end or its tear, in file order."""

    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, Attachment] = field(default_factory=dict)
    complete: bool = False          # the footer was reached
    tear: str | None = None         # what stopped the scan early
    good_bytes: int = 0             # offset just after the last record read whole

    def topic(self, channel_id: int) -> str:
        ch = self.channels.get(channel_id)
        return ch.topic if ch is not None else ""


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _chunk_messages(body: bytes, result: Scan, validate_crc: bool) -> list[tuple[int, int, bytes]]:
    """Decompress one chunk and split it into (channel id, log time, payload) triples."""
    _, _, size, crc = _CHUNK.unpack_from(body, 0)
    off = _CHUNK.size
    (clen,) = struct.unpack_from("<I", body, off)
    compression = body[off + 4:off + 4 + clen].decode()
    off += 4 + clen
    (dlen,) = struct.unpack_from("<Q", body, off)
    data = body[off + 8:off + 8 + dlen]
    if len(data) != dlen:
        raise ValueError("chunk shorter than its length")
    if compression == "zstd":
        buf = zstandard.decompress(data, max_output_size=size)
    elif compression == "":
        buf = data
    else:
        raise McapError(f"unsupported chunk compression {compression!r}")
    if len(buf) != size:
        raise ValueError("chunk decompresses to the wrong size")
    if validate_crc and crc and zlib.crc32(buf) != crc:
        raise ValueError("chunk CRC mismatch")
    out: list[tuple[int, int, bytes]] = []
    head, msg, n, off = _HEAD.unpack_from, _MSG.unpack_from, len(buf), 0
    while off < n:
        op, length = head(buf, off)
        off += 9
        if off + length > n:
            raise ValueError("record runs past the end of its chunk")
        if op == Opcode.MESSAGE:
            ch, _, log, _ = msg(buf, off)
            out.append((ch, log, buf[off + 22:off + length]))
        elif op == Opcode.CHANNEL:
            c = Channel.read(_stream(buf[off:off + length]))
            result.channels[c.id] = c
        off += length
    return out


def scan(f: IO[bytes], result: Scan, validate_crcs: bool = True) -> Iterator[tuple[int, int, bytes]]:
    """Yield the file's messages as (channel id, log time ns, payload) in file order; fill ``result``
    with channels, metadata, attachments and how the file ends.

    Stops at the first record that cannot be read whole (a killed writer's tail) and says
    so in ``result.tear``; everything before it is yielded. Chunks are all-or-nothing.
    Index and summary records are skipped: the scan needs none of them.
    """
    if f.read(len(MAGIC)) != MAGIC:
        result.tear = "not an MCAP file (bad magic)"
        return
    pos = result.good_bytes = len(MAGIC)
    while True:
        head = f.read(_HEAD.size)
        if len(head) < _HEAD.size:
            result.tear = f"file ends at byte {pos + len(head)} without a footer"
            return
        op, length = _HEAD.unpack(head)
        if length > RECORD_LIMIT:
            result.tear = f"record at byte {pos} claims {length} bytes"
            return
        body = f.read(length)
        if len(body) < length:
            result.tear = f"record (opcode 0x{op:02X}) at byte {pos} cut off after {len(body)} of {length} bytes"
            return
        messages: list[tuple[int, int, bytes]] = []
        try:
            if op == Opcode.CHUNK:
                messages = _chunk_messages(body, result, validate_crcs)
            elif op == Opcode.MESSAGE:
                ch, _, log, _ = _MSG.unpack_from(body, 0)
                messages = [(ch, log, body[22:])]
            elif op == Opcode.CHANNEL:
                c = Channel.read(_stream(body))
                result.channels[c.id] = c
            elif op == Opcode.METADATA:
                m = Metadata.read(_stream(body))
                result.metadata[m.name] = dict(m.metadata)
            elif op == Opcode.ATTACHMENT:
                a = Attachment.read(_stream(body))
                result.attachments[a.name] = a
        except _TEAR_ERRORS as exc:
            result.tear = f"record (opcode 0x{op:02X}) at byte {pos} unreadable: {exc or type(exc).__name__}"
            return
        pos += _HEAD.size + length
        result.good_bytes = pos
        yield from messages
        if op == Opcode.FOOTER:
            result.complete = True
            return
