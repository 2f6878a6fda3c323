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
import numpy as np
from can.io.generic import MessageReader, MessageWriter

from rig.session import schema as S

StringPathLike = Union[str, "Path"]


class McapWriter(MessageWriter):
    """Writes every message it is given to ``/can/rx`` (or ``/can/tx`` if not is_rx); CAN FD
    frames with more than 8 bytes to ``/can/fd/rx`` / ``/can/fd/tx``."""

    def __init__(self, file: StringPathLike | IO[bytes], append: bool = False, flush_interval: float = 1.0,
                 **kwargs: Any) -> None:
        from rig.session.writer_proc import FrameLog, open_session_mcap
        if append:
            raise ValueError("MCAP logs cannot be appended to; write a new file")
        if isinstance(file, (str, Path)):
            self.file: IO[bytes] = open(file, "wb")
            self._own = True
        else:
            self.file, self._own = file, False
        self._mcap, ch = open_session_mcap(self.file, 1 << 20)
        now = time.time_ns()
        self._mcap.add_metadata(S.META_CAN_LOG, {"format": S.FORMAT, "format_version": S.FORMAT_VERSION,
                                                 "writer": "rig.session.canio.McapWriter", "start_ns": str(now)})
        self._log = FrameLog(self._mcap, ch, True, now, 0)
        self._pending: list[bytes] = []
        self.flush_interval = flush_interval
        self._last_flush = time.monotonic()
        self._stopped = False
        self._mcap.flush()          # the header, schemas and channels on disk: the log has begun

    def on_message_received(self, msg: can.Message) -> None:
        ts = float(msg.timestamp)
        data = bytes(msg.data)[:64]
        flags = (msg.is_extended_id | msg.is_remote_frame << 1 | msg.is_error_frame << 2 | msg.is_fd << 3
                 | msg.bitrate_switch << 4 | msg.error_state_indicator << 5 | (not msg.is_rx) << 6)
        # log time: the bus timestamp (or now, for a frame without one)
        self._pending.append(S.FRAME_RECORD.pack(ts if ts > 0 else time.time(), ts, msg.arbitration_id, flags,
                                                 msg.dlc, len(data), 0, data))
        now = time.monotonic()
        if len(self._pending) >= 4096 or now - self._last_flush >= self.flush_interval:   # bound what a crash loses
            self._drain()
            self._mcap.flush()
            self._last_flush = now

    def _drain(self) -> None:
        if self._pending:
            self._log.add(b"".join(self._pending))
            self._pending = []

    def file_size(self) -> int:
        return self.file.tell()

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self._drain()
        self._mcap.finish()
        if self._own:
            self.file.close()
        else:
            self.file.flush()


_new_message = can.Message.__new__


class McapReader(MessageReader):
    """Yields the frames of a ``.mcap`` file (rig session or McapWriter log) as can.Message.

    Raises ``ValueError`` with one line naming the file for anything that is not a rig
    session or log (empty, not MCAP, another writer's channels). A torn or damaged file
    plays up to its first problem, and then raises ``ValueError`` saying where, so a
    ``python -m can.player`` run cannot look complete when it is not. ``scan`` holds
    the findings.
    """

    def __init__(self, file: StringPathLike | IO[bytes], **kwargs: Any) -> None:
        from rig.session.mcapfile import Scan
        from rig.session.reader import SessionError, read_frames
        name = file if isinstance(file, (str, Path)) else getattr(file, "name", "<stream>")
        try:
            if isinstance(file, (str, Path)):
                self.scan, self._frames = read_frames(file)
            else:
                import tempfile
                with tempfile.NamedTemporaryFile(suffix=".mcap") as tmp:
                    tmp.write(file.read())
                    tmp.flush()
                    self.scan, self._frames = read_frames(tmp.name)
        except SessionError as exc:
            raise ValueError(str(exc)) from None
        self.file = None
        self.name = str(name)
        if not isinstance(self.scan, Scan):
            raise ValueError(f"{name}: unreadable")

    def __iter__(self) -> Generator[can.Message, None, None]:
        fr = self._frames
        new, M = _new_message, can.Message
        if isinstance(fr, list):             # format 1 (JSON) files
            for f in fr:
                yield M(timestamp=f.timestamp, arbitration_id=f.arbitration_id, is_extended_id=f.extended,
                        is_remote_frame=f.remote, is_error_frame=f.error, is_fd=f.fd, bitrate_switch=f.brs,
                        error_state_indicator=f.esi, dlc=f.dlc, data=f.data, is_rx=not f.tx, check=False)
        else:
            c = fr.columns
            lens = c["len"].tolist()
            raw = fr.data.tobytes()
            w = fr.data.shape[1]
            offs = (np.arange(len(lens)) * w).tolist()
            for ts, cob, ext, rtr, err, fd, brs, esi, dlc, tx, n, o in zip(
                    c["timestamp"].tolist(), c["id"].tolist(), c["is_extended"].astype(bool).tolist(),
                    c["is_rtr"].astype(bool).tolist(), c["is_error"].astype(bool).tolist(),
                    c["is_fd"].astype(bool).tolist(), c["bitrate_switch"].astype(bool).tolist(),
                    c["error_state_indicator"].astype(bool).tolist(), c["dlc"].tolist(), c["tx"].tolist(), lens,
                    offs):
                m = new(M)                     # slot by slot: Message.__init__ re-validates every field
                m.timestamp = ts
                m.arbitration_id = cob
                m.is_extended_id = ext
                m.is_remote_frame = rtr
                m.is_error_frame = err
                m.channel = None
                m.dlc = dlc
                m.data = bytearray(raw[o:o + n])
                m.is_fd = fd
                m.is_rx = not tx
                m.bitrate_switch = brs
                m.error_state_indicator = esi
                yield m
        if self.scan.damage or self.scan.tear:
            raise ValueError(f"{self.name}: {self.scan.state()}")

    def stop(self) -> None:
        pass


__all__ = ["McapWriter", "McapReader"]
