"""python-can log-format plugin for ``.mcap``: ``can.Logger``/``can.LogReader`` (and so
``python -m can.logger -f x.mcap``, ``python -m can.player x.mcap``) read and write the
frame channels of a rig session.

Registered in pyproject.toml under the ``can.io.message_writer`` / ``can.io.message_reader``
entry points with the key ``.mcap``. The writer produces the session format's frame
channels (``/can/rx`` for received frames, ``/can/tx`` for ``is_rx=False`` ones) with the
same schemas, so rig's replay reads its logs; the reader yields the frames of either kind
of file in file order (chronological), as can.Message objects. Only can.Message here: no
rig layout, no loop.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import IO, Any, Generator, Union

import can
from can.io.generic import MessageReader, MessageWriter

from . import schema as S
from .mcapfile import Scan, open_writer, scan
from .reader import frame_from_payload

StringPathLike = Union[str, "Path"]


class McapWriter(MessageWriter):
    """Writes every message it is given to ``/can/rx`` (or ``/can/tx`` if not is_rx)."""

    def __init__(self, file: StringPathLike | IO[bytes], append: bool = False, flush_interval: float = 1.0,
                 **kwargs: Any) -> None:
        if append:
            raise ValueError("MCAP logs cannot be appended to; write a new file")
        if isinstance(file, (str, Path)):
            self.file: IO[bytes] = open(file, "wb")
            self._own = True
        else:
            self.file, self._own = file, False
        self._mcap, self._ch = open_writer(self.file)
        now = time.time_ns()
        self._mcap.add_metadata("can_log", {"format": S.FORMAT, "format_version": S.FORMAT_VERSION,
                                            "writer": "rig.session.canio.McapWriter",
                                            "start_ns": str(now)})
        self._seq = dict.fromkeys(self._ch.values(), 0)
        self.flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        ch = self._ch[S.TOPIC_RX if msg.is_rx else S.TOPIC_TX]
        ts = float(msg.timestamp)
        log = round(ts * 1e9) if ts > 0 else time.time_ns()
        self._seq[ch] += 1
        payload = S.encode_frame(ts, msg.arbitration_id, None, msg.is_extended_id, msg.is_remote_frame,
                                 msg.is_error_frame, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator,
                                 msg.dlc, bytes(msg.data))
        self._mcap.add_message(ch, log, payload, log, self._seq[ch])
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval:     # bound what a crash can lose
            self._mcap.flush()
            self._last_flush = now

    def file_size(self) -> int:
        return self.file.tell()

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self._mcap.finish()
        if self._own:
            self.file.close()
        else:
            self.file.flush()


class McapReader(MessageReader):
    """Yields the frames of a ``.mcap`` file (rig session or McapWriter log) as can.Message.

    Reads sequentially and stops cleanly at a tear, so a log whose writer was killed
    still plays up to its last complete chunk; ``scan.tear`` says where it stopped.
    """

    def __init__(self, file: StringPathLike | IO[bytes], **kwargs: Any) -> None:
        if isinstance(file, (str, Path)):
            self.file: IO[bytes] = open(file, "rb")
            self._own = True
        else:
            self.file, self._own = file, False
        self.scan = Scan()

    def __iter__(self) -> Generator[can.Message, None, None]:
        for channel_id, log_time, data in scan(self.file, self.scan):
            topic = self.scan.topic(channel_id)
            if topic not in S.FRAME_TOPICS:
                continue
            f = frame_from_payload(topic == S.TOPIC_TX, log_time, data)
            yield can.Message(timestamp=f.timestamp, arbitration_id=f.arbitration_id,
                              is_extended_id=f.extended, is_remote_frame=f.remote, is_error_frame=f.error,
                              is_fd=f.fd, bitrate_switch=f.brs, error_state_indicator=f.esi, dlc=f.dlc,
                              data=f.data, is_rx=not f.tx, check=False)

    def stop(self) -> None:
        if self._own:
            self.file.close()


__all__ = ["McapWriter", "McapReader"]
