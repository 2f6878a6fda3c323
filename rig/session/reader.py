"""Reading a session file back: metadata, config, per-tick arrays, events and frames.

Uses the sequential tear-tolerant scan of mcapfile, so a session whose process was
killed loads up to its last complete chunk (``complete`` False, ``tear`` says why).
Everything a report needs comes from the file itself: the resolved config it ran with,
the tick rows, the counters of its result record.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, NamedTuple

import numpy as np

from ..records import TICK_FIELDS
from . import schema as S
from .mcapfile import Scan, scan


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


def frame_from_payload(tx: bool, log_time: int, payload: bytes) -> Frame:
    d = S.decode_frame(payload)
    return Frame(tx, log_time, d["timestamp"], d["id"], d.get("name"), d["extended"], d["remote"], d["error"],
                 d["fd"], d["brs"], d["esi"], d["dlc"], d["data"])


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
    tear: str | None
    good_bytes: int
    file_size: int
    message_counts: dict[str, int] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.ticks["k"])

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
        return json.loads(self.result["counters"])


def _tick_arrays(rows: list[bytes]) -> dict[str, np.ndarray]:
    decoded = json.loads(b"[" + b",".join(rows) + b"]") if rows else []
    ks = np.array([d["k"] for d in decoded], dtype=np.int64)
    size = int(ks.max()) + 1 if len(ks) else 0
    if len(ks) and not np.array_equal(ks, np.arange(size)):
        raise SessionError("tick rows are not consecutive from 0 (not a file rig wrote?)")
    out: dict[str, np.ndarray] = {"k": ks}
    for name, dtype in TICK_FIELDS.items():
        if dtype == "f8":
            out[name] = np.array([d[name] for d in decoded], dtype=np.float64).reshape(size)
        else:
            out[name] = np.array([d[name] for d in decoded], dtype=dtype).reshape(size)
    return out


def load_session(path: Path | str, frames: bool = False) -> Session:
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise SessionError(f"{path}: cannot open ({exc.strerror or exc})") from None
    sc = Scan()
    rows: list[bytes] = []
    events: list[dict[str, Any]] = []
    frame_list: list[Frame] | None = [] if frames else None
    counts: dict[str, int] = {}
    with f:
        size = path.stat().st_size
        for channel_id, log_time, data in scan(f, sc):
            topic = sc.topic(channel_id)
            counts[topic] = counts.get(topic, 0) + 1
            if topic == S.TOPIC_TICK:
                rows.append(data)
            elif topic == S.TOPIC_EVENT:
                events.append(json.loads(data))
            elif frame_list is not None and topic in S.FRAME_TOPICS:
                frame_list.append(frame_from_payload(topic == S.TOPIC_TX, log_time, data))
    meta = sc.metadata.get(S.META_SESSION)
    if meta is None or meta.get("format") != S.FORMAT:
        why = f" ({sc.tear})" if sc.tear and not sc.metadata else ""
        raise SessionError(f"{path}: not a rig session file{why}")
    try:
        config = json.loads(sc.metadata[S.META_CONFIG]["resolved"])
    except (KeyError, ValueError):
        raise SessionError(f"{path}: session has no resolved config record") from None
    return Session(path=path, meta=meta, config=config, result=sc.metadata.get(S.META_RESULT),
                   ticks=_tick_arrays(rows), events=events, frames=frame_list,
                   attachments={name: a.data for name, a in sc.attachments.items()},
                   complete=sc.complete, tear=sc.tear, good_bytes=sc.good_bytes, file_size=size,
                   message_counts=counts)


def iter_frames(path: Path | str, scan_result: Scan | None = None) -> Iterator[Frame]:
    """The frames of a session (or of any file with /can/tx, /can/rx channels) in file order, streamed."""
    sc = scan_result if scan_result is not None else Scan()
    with open(path, "rb") as f:
        for channel_id, log_time, data in scan(f, sc):
            topic = sc.topic(channel_id)
            if topic in S.FRAME_TOPICS:
                yield frame_from_payload(topic == S.TOPIC_TX, log_time, data)
