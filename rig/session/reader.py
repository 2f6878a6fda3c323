"""Reading a session file back: metadata, config, per-tick arrays, events and frames.

Only the channels asked for are decoded (the ticks' chunks without the frames' when the
data-section CRC vouches for the rest), and the fixed CDR layouts are decoded with one
numpy view per chunk. Format 1 (JSON) files are read too.

Damage is found and said with where (mcapfile.scan; here: per-channel sequence numbers
1, 2, ... and the summary's message counts): data from the first problem on is not
used, so what is read is always a true prefix of what was written. A torn file (a killed
writer) loads up to its last complete chunk (``complete`` False, ``tear`` says where).
"""
from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from rig.control.records import TICK_FIELDS
from rig.session import schema as S
from rig.session.mcapfile import Block, Scan, fixed_stride, scan


class SessionError(Exception):
    """A file that is not a readable rig session; the message is one line for the user."""


class Frame(NamedTuple):
    tx: bool
    log_time: int                 # ns, the session timeline
    timestamp: float              # bus timestamp, s
    arbitration_id: int
    name: str | None
    extended: bool
    remote: bool
    error: bool
    fd: bool
    brs: bool
    esi: bool
    dlc: int
    data: bytes


FRAME_COLUMNS = ("tx", "log", "timestamp", "id", "is_extended", "is_rtr", "is_error", "is_fd", "bitrate_switch",
                 "error_state_indicator", "dlc", "len")


@dataclass
class Frames:
    """All frames of a session as columns (file order), payloads as one (n, 64) byte array."""
    columns: dict[str, np.ndarray]
    data: np.ndarray
    names: dict[int, str]

    def __len__(self) -> int:
        return len(self.columns["id"])

    def payload(self, i: int) -> bytes:
        return self.data[i, :self.columns["len"][i]].tobytes()

    def to_list(self) -> list[Frame]:
        c = self.columns
        names = self.names
        out = []
        lens = c["len"].tolist()
        rows = self.data.tobytes()
        w = self.data.shape[1] if self.data.ndim == 2 else 64
        for i, (tx, log, ts, cob, ext, rtr, err, fd, brs, esi, dlc) in enumerate(zip(
                *(c[k].tolist() for k in FRAME_COLUMNS[:-1]))):
            out.append(Frame(bool(tx), log, ts, cob, None if ext else names.get(cob), bool(ext), bool(rtr),
                             bool(err), bool(fd), bool(brs), bool(esi), dlc, rows[i * w:i * w + lens[i]]))
        return out


@dataclass
class Session:
    path: Path
    meta: dict[str, str]
    config: dict[str, Any]                 # the resolved config it ran with (RigConfig.resolved())
    result: dict[str, str] | None          # None: the run did not end cleanly (killed, torn)
    ticks: dict[str, np.ndarray]           # "k" and TICK_FIELDS columns, row k = tick k
    events: list[dict[str, Any]]
    frames: list[Frame] | None             # None unless loaded with frames=True
    attachments: dict[str, bytes]
    complete: bool
    tear: str | None                       # torn or damaged: the one line that says where
    good_bytes: int
    file_size: int
    message_counts: dict[str, int] = field(default_factory=dict)
    damage: list[str] = field(default_factory=list)     # every problem found, each with its byte offset
    frame_table: Frames | None = None

    @property
    def n(self) -> int:
        return len(self.ticks["k"])

    @property
    def damaged(self) -> bool:
        return bool(self.damage)

    @property
    def state(self) -> str:
        """'complete', or 'torn: … where' / 'damaged: … where'."""
        return "complete" if self.complete else (self.tear or "incomplete")

    @property
    def scheme(self) -> str:
        return self.meta.get("scheme", "?")

    @property
    def clock(self) -> str:
        return self.meta.get("clock", "?")

    @property
    def loop(self) -> dict[str, Any]:
        return self.config["control"]["loop"]

    @property
    def trajectory(self) -> dict[str, Any]:
        return self.config["control"]["trajectory"]

    @property
    def period(self) -> float:
        return float(self.loop["period"])

    @property
    def name(self) -> str:
        return self.path.stem

    def counters(self) -> dict[str, int]:
        if self.result is None or "counters" not in self.result:
            return {}
        try:
            c = json.loads(self.result["counters"])
        except ValueError:
            return {}
        return c if isinstance(c, dict) else {}


# -- decoding the channels --

_HDR_CACHE: dict[int, np.dtype] = {}


def _header_view(data: bytes, stride: int) -> np.ndarray:
    dt = _HDR_CACHE.get(stride)
    if dt is None:
        dt = _HDR_CACHE[stride] = np.dtype({"names": ["channel", "seq", "log"], "formats": ["<u2", "<u4", "<u8"],
                                            "offsets": [9, 11, 15], "itemsize": stride})
    return np.frombuffer(data, dt)


@dataclass
class _Part:
    offset: int                 # the block's file offset
    seq: np.ndarray
    log: np.ndarray
    values: Any                 # structured array (CDR) or list of payloads (others)
    pos: np.ndarray             # each message's place in its block (file order across channels)


class _Channels:
    """Per channel: the decoded parts, block by block."""

    def __init__(self, sc: Scan, wanted: set[int]) -> None:
        self.sc = sc
        self.wanted = wanted
        self.parts: dict[int, list[_Part]] = {c: [] for c in wanted}
        self.dtypes: dict[int, np.dtype | None] = {}
        for c in wanted:
            ch = sc.channels[c]
            sch = sc.schemas.get(ch.schema_id)
            dt = None
            if ch.message_encoding == S.MESSAGE_ENCODING and sch is not None and sch.encoding == S.SCHEMA_ENCODING:
                dt = S.cdr_dtype(sch.data.decode("utf-8", "replace"))
            self.dtypes[c] = dt

    def add(self, block: Block) -> None:
        data = block.data
        stride = fixed_stride(data)
        if stride >= 35:
            hdr = _header_view(data, stride)
            chans = np.unique(hdr["channel"])
            if all(self.dtypes.get(int(c)) is not None and 35 + self.dtypes[int(c)].itemsize == stride
                   for c in chans if int(c) in self.wanted):
                for c in chans.tolist():
                    if c not in self.wanted:
                        continue
                    rec = np.frombuffer(data, S.record_dtype(self.dtypes[c]))
                    if len(chans) > 1:
                        pos = np.flatnonzero(hdr["channel"] == c)
                        rec = rec[pos]
                    else:
                        pos = np.arange(len(rec))
                    if not (rec["cdr"] == S.CDR_MAGIC).all():
                        raise ValueError(f"channel {self.sc.topic(c)}: not little-endian CDR")
                    self.parts[c].append(_Part(block.offset, rec["seq"], rec["log"], rec["msg"], pos))
                return
        # general case: walk the records
        per: dict[int, tuple[list, list, list, list]] = {}
        pos, n, i = 0, len(data), 0
        while pos < n:
            op, length = struct.unpack_from("<BQ", data, pos)
            if op == 0x05:
                ch, seq, log, _ = struct.unpack_from("<HIQQ", data, pos + 9)
                if ch in self.wanted:
                    p = per.setdefault(ch, ([], [], [], []))
                    p[0].append(seq)
                    p[1].append(log)
                    p[2].append(bytes(data[pos + 31:pos + 9 + length]))
                    p[3].append(i)
            pos += 9 + length
            i += 1
        for ch, (seqs, logs, payloads, places) in per.items():
            dt = self.dtypes[ch]
            values: Any = payloads
            if dt is not None:
                if any(len(p) != 4 + dt.itemsize or p[:4] != S.CDR_HEADER for p in payloads):
                    raise ValueError(f"channel {self.sc.topic(ch)}: a message does not have its schema's layout")
                values = np.frombuffer(b"".join(p[4:] for p in payloads), dt)
            self.parts[ch].append(_Part(block.offset, np.array(seqs, np.int64), np.array(logs, np.int64), values,
                                        np.array(places, np.int64)))

    def check_sequences(self) -> int | None:
        """Damage where a channel's sequence numbers are not 1, 2, 3, ...: the file offset to cut at."""
        cut = None
        for ch, parts in self.parts.items():
            expect = 1
            for p in parts:
                seq = np.asarray(p.seq, np.int64)
                if not len(seq):
                    continue
                good = seq == np.arange(expect, expect + len(seq))
                if not good.all():
                    i = int(np.argmin(good))
                    got = int(seq[i])
                    want = expect + i
                    topic = self.sc.topic(ch)
                    what = (f"{topic}: messages {want}–{got - 1} missing (chunk missing or skipped)" if got > want else
                            f"{topic}: message {got} again where {want} was due (chunk duplicated or out of order)")
                    self.sc.fail(p.offset, what)
                    cut = p.offset if cut is None else min(cut, p.offset)
                    break
                expect += len(seq)
        return cut

    def check_counts(self) -> None:
        """The summary's per-channel message counts against what the data section held."""
        st = self.sc.statistics
        if st is None or self.sc.damage:
            return
        for ch, parts in self.parts.items():
            n = sum(len(p.seq) for p in parts)
            want = st.channel_message_counts.get(ch)
            if want is not None and want != n:
                last = parts[-1].offset if parts else 8
                self.sc.fail(last, f"{self.sc.topic(ch)}: the summary counts {want} messages, the data section "
                                   f"holds {n} (a chunk after this one missing?)")

    def drop_from(self, offset: int) -> None:
        for ch in self.parts:
            self.parts[ch] = [p for p in self.parts[ch] if p.offset < offset]


def _scan(path: Path, topics: set[str] | None) -> Scan:
    def wanted(ch) -> bool:
        return ch is None or topics is None or ch.topic in topics
    try:
        sc = scan(str(path), wanted if topics is not None else None)
    except OSError as exc:
        raise SessionError(f"{path}: cannot open ({exc.strerror or exc})") from None
    if sc.not_mcap:
        raise SessionError(f"{path}: not a rig session file ({sc.not_mcap})")
    _place_unplaced_damage(sc)
    return sc


def _place_unplaced_damage(sc: Scan) -> None:
    """A data-section CRC mismatch that no record's own check placed: if every schema and channel
    is exactly rig's (format 2), the damage is in a metadata or header record, and the chunks (each checked
    by its own CRC) are intact: their data is used, the file still reported damaged."""
    if not sc.unplaced_crc_damage or len(sc.damage) != 1 or not sc.channels:
        return
    for ch in sc.channels.values():
        name = S.TOPIC_SCHEMAS.get(ch.topic)
        schema = sc.schemas.get(ch.schema_id)
        if (name is None or schema is None or schema.name != name or ch.message_encoding != S.MESSAGE_ENCODING
                or schema.encoding != S.SCHEMA_ENCODING or bytes(schema.data) != S.SCHEMAS[name].encode()):
            return
    sc.damage[0] = (sc.damage[0].split(", outside the chunks")[0] + ": a metadata or header record is damaged "
                    "(the schemas, channels, attachments and every chunk check out, so the messages are used)")
    sc.good_bytes = sc.file_size


def _decode(path: Path, sc: Scan, topics: set[str]) -> _Channels:
    ids = {c for c, ch in sc.channels.items() if ch.topic in topics}
    chans = _Channels(sc, ids)
    for block in sc.blocks:
        if block.offset >= sc.good_bytes:
            break
        try:
            chans.add(block)
        except (ValueError, struct.error) as exc:
            sc.fail(block.offset, f"chunk unreadable: {exc}")
            break
    cut = chans.check_sequences()
    if cut is not None:
        chans.drop_from(cut)
    chans.drop_from(sc.good_bytes)
    if cut is None:
        chans.check_counts()
    return chans


def _state(sc: Scan) -> tuple[bool, str | None]:
    complete = sc.complete and not sc.damage
    if sc.damage or sc.tear:
        return complete, sc.state()
    return complete, None


# -- the session --

_REQUIRED = (("control", "loop", "period"), ("control", "loop", "settle_time"), ("control", "trajectory", "amplitude"),
             ("control", "trajectory", "frequency"), ("control", "sensing"), ("control", "controller"),
             ("can", "encoder_counts_per_rev"), ("plant",))


def _check_config(path: Path, config: Any) -> None:
    for keys in _REQUIRED:
        node = config
        for k in keys:
            if not isinstance(node, dict) or k not in node:
                raise SessionError(f"{path}: not a rig session file (its resolved config has no {'.'.join(keys)})")
            node = node[k]
        if keys[-1] in ("period", "amplitude", "frequency", "settle_time", "encoder_counts_per_rev"):
            if isinstance(node, bool) or not isinstance(node, (int, float)) or not math.isfinite(node) or node < 0 \
                    or (keys[-1] != "settle_time" and node == 0):
                raise SessionError(f"{path}: not a rig session file ({'.'.join(keys)} = {str(node)[:40]!r})")


def _rig_topic(sc: Scan, path: Path, topic: str, version: str) -> list[int]:
    """The channel ids of ``topic``, checked to be rig's own encoding (else: not a rig session)."""
    out = []
    for cid, ch in sc.channels.items():
        if ch.topic != topic:
            continue
        sch = sc.schemas.get(ch.schema_id)
        name = sch.name if sch else "?"
        ok = (ch.message_encoding == S.MESSAGE_ENCODING and name == S.TOPIC_SCHEMAS[topic]) if version == "2" else \
            (ch.message_encoding == "json" and name in (S.JSON_FRAME, S.JSON_TICK, S.JSON_EVENT))
        if not ok:
            raise SessionError(f"{path}: not a rig session file (channel {topic} is {ch.message_encoding or '?'} "
                               f"with schema {name!r})")
        out.append(cid)
    return out


def _meta(sc: Scan, path: Path, name: str = S.META_SESSION) -> tuple[dict[str, str], str]:
    meta = sc.metadata.get(name)
    if meta is None or meta.get("format") != S.FORMAT:
        why = f" ({sc.state()})" if (sc.tear or sc.damage) and not sc.metadata else ""
        raise SessionError(f"{path}: not a rig session file{why}")
    version = meta.get("format_version", "")
    if version not in S.READ_VERSIONS:
        raise SessionError(f"{path}: rig session format version {version!r}; this rig reads "
                           f"{', '.join(S.READ_VERSIONS)}")
    return meta, version


def _tick_arrays_v2(parts: list[_Part]) -> dict[str, np.ndarray]:
    vals = [p.values for p in parts]
    arr = np.concatenate(vals) if vals else np.zeros(0, S.TICK_DTYPE)
    n = len(arr)
    out: dict[str, np.ndarray] = {"k": arr["k"].astype(np.int64) if n else np.zeros(0, np.int64)}
    for name, dtype in TICK_FIELDS.items():
        if arr.dtype.names and name in arr.dtype.names:
            out[name] = np.ascontiguousarray(arr[name], dtype=dtype)
        else:                                   # a column this file's version did not have
            out[name] = np.full(n, np.nan if dtype == "f8" else 0, dtype=dtype)
    return out


def _tick_arrays_v1(parts: list[_Part]) -> dict[str, np.ndarray]:
    rows = [r for p in parts for r in p.values]
    decoded = json.loads(b"[" + b",".join(rows) + b"]") if rows else []
    out: dict[str, np.ndarray] = {"k": np.array([d["k"] for d in decoded], dtype=np.int64)}
    for name, dtype in TICK_FIELDS.items():
        col = [d.get(name) for d in decoded]
        out[name] = np.array([math.nan if v is None else v for v in col] if dtype == "f8" else col, dtype=dtype)
    return out


def _frames_v2(chans: _Channels, sc: Scan, names: dict[int, str]) -> Frames:
    """Frames of all frame channels, merged back into file order (block, then position)."""
    pieces = []
    for cid in chans.parts:
        topic = sc.topic(cid)
        if topic not in S.FRAME_TOPICS:
            continue
        for p in chans.parts[cid]:
            pieces.append((p.offset, p, topic in S.TX_TOPICS))
    if not pieces:
        return Frames({k: np.zeros(0) for k in FRAME_COLUMNS}, np.zeros((0, 64), np.uint8), names)
    cols: dict[str, list] = {k: [] for k in FRAME_COLUMNS}
    datas, order_keys = [], []
    for off, p, tx in pieces:
        v = p.values
        n = len(v)
        cols["tx"].append(np.full(n, tx))
        cols["log"].append(np.asarray(p.log, np.int64))
        for k in FRAME_COLUMNS[2:-1]:
            cols[k].append(v[k])
        width = v["data"].shape[1]
        cols["len"].append(np.minimum(v["len"], width))     # never past the payload's own bytes
        d = np.zeros((n, 64), np.uint8)
        d[:, :width] = v["data"]
        datas.append(d)
        order_keys.append(np.stack([np.full(n, off, np.int64), np.asarray(p.pos, np.int64)]))
    merged = {k: np.concatenate(v) for k, v in cols.items()}
    data = np.concatenate(datas)
    if len(pieces) > 1:
        key = np.concatenate(order_keys, axis=1)
        order = np.lexsort((key[1], key[0]))     # file order: block, then place in the block
        merged = {k: v[order] for k, v in merged.items()}
        data = data[order]
    return Frames(merged, data, names)


def _frames_v1(chans: _Channels, sc: Scan) -> list[Frame]:
    items = []
    for cid, parts in chans.parts.items():
        topic = sc.topic(cid)
        if topic not in S.FRAME_TOPICS:
            continue
        for p in parts:
            for i, log, payload in zip(p.pos.tolist(), p.log.tolist(), p.values):
                items.append((p.offset, i, topic == S.TOPIC_TX, log, payload))
    items.sort(key=lambda x: (x[0], x[1]))
    out = []
    for _, _, tx, log, payload in items:
        d = S.decode_json_frame(payload)
        out.append(Frame(tx, log, d["timestamp"], d["id"], d.get("name"), d["extended"], d["remote"], d["error"],
                         d["fd"], d["brs"], d["esi"], d["dlc"], d["data"]))
    return out


def frame_names(meta: dict[str, str]) -> dict[int, str]:
    try:
        return {int(k): str(v) for k, v in json.loads(meta.get("frame_names", "{}")).items()}
    except (ValueError, AttributeError, TypeError):
        return {}


def _said_damaged(exc: SessionError, sc: Scan, path: Path) -> SessionError:
    """A refusal of a file found torn or damaged says so first: what looks foreign in it (a
    schema, a channel, the session record) may be the damage itself."""
    text = str(exc)
    if not (sc.damage or sc.tear) or "damaged" in text or "torn" in text:
        return exc
    return SessionError(f"{path}: {sc.state()}; so: {text.removeprefix(f'{path}: ')}")


def load_session(path: Path | str, frames: bool = False, ticks: bool = True, events: bool = True) -> Session:
    """The session in ``path``; ``frames``: also its frames (list of Frame; ``frame_table`` as columns)."""
    path = Path(path)
    topics = set()
    if ticks:
        topics.add(S.TOPIC_TICK)
    if events:
        topics.add(S.TOPIC_EVENT)
    if frames:
        topics.update(S.FRAME_TOPICS)
    sc = _scan(path, topics)
    try:
        meta, version = _meta(sc, path)
        try:
            config = json.loads(sc.metadata[S.META_CONFIG]["resolved"])
        except (KeyError, ValueError):
            if sc.tear or sc.damage:
                raise SessionError(f"{path}: {sc.state()}, before its config record") from None
            raise SessionError(f"{path}: not a rig session file (no resolved config record)") from None
        _check_config(path, config)
        for t in S.TOPIC_SCHEMAS:
            _rig_topic(sc, path, t, version)
    except SessionError as exc:
        raise _said_damaged(exc, sc, path) from None
    try:
        chans = _decode(path, sc, topics)
        by_topic: dict[str, list[_Part]] = {}
        for cid, parts in chans.parts.items():
            by_topic.setdefault(sc.topic(cid), []).extend(parts)
        tick_parts = by_topic.get(S.TOPIC_TICK, [])
        tick_arrays = (_tick_arrays_v2 if version == "2" else _tick_arrays_v1)(tick_parts)
        if len(tick_arrays["k"]) and not np.array_equal(tick_arrays["k"], np.arange(len(tick_arrays["k"]))):
            raise SessionError(f"{path}: tick rows are not consecutive from 0 (not a file rig wrote?)")
        event_list = []
        for p in sorted(by_topic.get(S.TOPIC_EVENT, []), key=lambda p: p.offset):
            for payload in p.values:
                event_list.append(S.decode_event(payload) if version == "2" else S.decode_json_event(payload))
        frame_list, table = None, None
        if frames:
            if version == "2":
                table = _frames_v2(chans, sc, frame_names(meta))
                frame_list = table.to_list()
            else:
                frame_list = _frames_v1(chans, sc)
    except (ValueError, KeyError, TypeError, struct.error) as exc:
        raise SessionError(f"{path}: not a readable rig session ({type(exc).__name__}: {str(exc)[:80]})") from None
    counts = {sc.topic(c): sum(len(p.seq) for p in parts) for c, parts in chans.parts.items()}
    complete, tear = _state(sc)
    result = sc.metadata.get(S.META_RESULT)
    return Session(path=path, meta=meta, config=config, result=result,
                   ticks=tick_arrays, events=event_list, frames=frame_list,
                   attachments={name: a.data for name, a in sc.attachments.items()},
                   complete=complete, tear=tear, good_bytes=sc.good_bytes, file_size=sc.file_size,
                   message_counts=counts, damage=list(sc.damage), frame_table=table)


def read_frames(path: Path | str, need_session: bool = False) -> tuple[Scan, Frames | list[Frame]]:
    """The frames of a rig session or can log (rig.session.canio.McapWriter), as columns (format 2)
    or a list (format 1), with the scan that says whether the file is complete."""
    path = Path(path)
    sc = _scan(path, set(S.FRAME_TOPICS))
    meta = sc.metadata.get(S.META_SESSION)
    if meta is None and not need_session:
        meta = sc.metadata.get(S.META_CAN_LOG)
    if meta is None or meta.get("format") != S.FORMAT:
        why = f" ({sc.state()})" if (sc.tear or sc.damage) and not sc.metadata else ""
        raise SessionError(f"{path}: not a rig session or rig CAN log{why}")
    version = meta.get("format_version", "")
    if version not in S.READ_VERSIONS:
        raise SessionError(f"{path}: rig format version {version!r}; this rig reads {', '.join(S.READ_VERSIONS)}")
    for t in S.TOPIC_SCHEMAS:                 # every rig topic of the file is rig's own encoding
        _rig_topic(sc, path, t, version)
    try:
        chans = _decode(path, sc, set(S.FRAME_TOPICS))
        if version == "2":
            return sc, _frames_v2(chans, sc, frame_names(meta))
        return sc, _frames_v1(chans, sc)
    except (ValueError, KeyError, TypeError, struct.error) as exc:
        raise SessionError(f"{path}: frames unreadable ({type(exc).__name__}: {str(exc)[:80]})") from None
