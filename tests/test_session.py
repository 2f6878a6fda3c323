"""Sessions in MCAP: round trip, other readers, tears and kills, the python-can plugin."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk
from mcap.data_stream import ReadDataStream

from rig.commands.run import execute
from rig.control.loop import EXIT_INTERRUPTED, EXIT_OK
from rig.control.records import TICK_FIELDS
from rig.session import schema as S
from rig.session.canio import McapReader, McapWriter
from rig.session.reader import load_session
from rig.session.writer import SessionWriter
from rig.session.writer_proc import SharedFeed
from tests.helpers import lockstep_config


def _logged(result, name: str) -> np.ndarray:
    """A run's tick column as the session file keeps it (timing columns: schema.quantise_timing)."""
    col = result.records[name]
    return S.quantise_timing(col) if name in S.TIMING_FIELDS else col

REPO = Path(__file__).resolve().parents[1]


class Tee:
    """A sink that forwards to the session writer and keeps its own copy of every frame."""

    def __init__(self, writer: SessionWriter) -> None:
        self.writer, self.frames = writer, []

    def frame(self, msg: can.Message, tx: bool) -> None:
        self.frames.append((tx, msg.arbitration_id, bytes(msg.data)))
        self.writer.frame(msg, tx)

    def tick(self, k: int) -> None:
        self.writer.tick(k)

    def event(self, t: float, kind: str, **data) -> None:
        self.writer.event(t, kind, **data)

    def close(self) -> None:
        self.writer.close()

    def tick_columns(self, capacity: int):
        return self.writer.tick_columns(capacity)

    def attach(self, records) -> None:
        self.writer.attach(records)

    def set_result(self, result) -> None:
        self.writer.set_result(result)


def record_session(path: Path, duration: float = 1.0, scheme: str = "foh", **writer_options):
    cfg = lockstep_config(duration=duration, scheme=scheme)
    tee = Tee(SessionWriter(path, cfg, overrides={"loop": {"clock": "sim", "duration": duration},
                                                   "sensing": {"scheme": scheme},
                                                   "direction_check": {"enabled": False}}, **writer_options))
    try:
        result = execute(cfg, None, quiet=True, sink=tee)
    finally:
        tee.close()
    return cfg, result, tee.frames


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("session") / "s.mcap"
    cfg, result, frames = record_session(path, duration=1.0)
    return path, cfg, result, frames


def test_timing_columns_are_kept_within_half_a_quantum(session) -> None:
    # lateness/latency/cpu are perf_counter differences: whole ns plus float rounding that grows
    # with the clock's value (uptime). The file keeps them on the 2^-30 s grid, within 0.47 ns.
    # (Not "the same whole ns": after ~36 h of uptime the float noise plus the grid's half
    # quantum can pass 0.5 ns, and round(x * 1e9) would differ by one.)
    path, cfg, result, frames = session
    s = load_session(path)
    for name in S.TIMING_FIELDS:
        got, run = s.ticks[name], result.records[name]
        assert np.isnan(got).tolist() == np.isnan(run).tolist(), name
        ok = np.isfinite(run)
        assert ok.sum() > 900, name
        if name != "lateness":                                      # lockstep has no deadlines: 0
            assert len(np.unique(run[ok])) > 100, name                  # measured, not constant
        assert np.all(got[ok] * 2.0 ** 30 == np.round(got[ok] * 2.0 ** 30)), name        # on the grid
        assert np.max(np.abs(got[ok] - run[ok])) <= 2.0 ** -31, name


def test_quantise_timing_rounds_to_the_binary_grid() -> None:
    q = S.TIMING_QUANTUM_S
    x = np.array([0.0, 1e-9, -2.5e-6, 50043e-9, 3 * q + 0.4 * q, 3 * q + 0.6 * q, np.nan, 1.5])
    y = S.quantise_timing(x)
    assert y[0] == 0.0 and np.isnan(y[6]) and y[7] == 1.5
    assert y[4] == 3 * q and y[5] == 4 * q
    assert np.all(np.abs(y[:6] - x[:6]) <= q / 2)
    assert np.round(y[3] * 1e9) == 50043 and np.round(y[1] * 1e9) == 1


def test_lockstep_session_round_trips(session) -> None:
    path, cfg, result, frames = session
    assert result.exit_code == EXIT_OK
    s = load_session(path, frames=True)
    assert s.complete and s.tear is None
    assert s.n == result.records.n == 1000
    assert np.array_equal(s.ticks["k"], np.arange(1000))
    for name in TICK_FIELDS:                     # every tick, every column, bit for bit
        assert np.array_equal(s.ticks[name], _logged(result, name), equal_nan=True), name
    assert [(f.tx, f.arbitration_id, f.data) for f in s.frames] == frames     # every frame, in order
    assert sum(f.tx for f in s.frames) > 2000 and sum(not f.tx for f in s.frames) > 3000
    assert s.frames[0].name == "nmt" and any(f.name == "encoder_position" for f in s.frames)
    assert [e["kind"] for e in s.events] == ["boot_up", "boot_up", "start", "stop"]   # NMT handshake first
    assert s.meta["scheme"] == "foh" and s.meta["clock"] == "sim"
    assert json.loads(s.meta["overrides"]) == {"loop": {"clock": "sim", "duration": 1.0}, "sensing": {"scheme": "foh"},
                                               "direction_check": {"enabled": False}}
    assert s.config == json.loads(S.to_json(cfg.resolved()))
    assert {n: d.decode() for n, d in s.attachments.items()} == {f"configs/{n}": t for n, t in cfg.files.items()}
    assert s.counters() == vars(result.counters) and s.result["reason"] == "completed"
    assert s.result["dropped"] == "0"


def test_every_channel_decodes_through_the_schema_in_the_file(session) -> None:
    """What Foxglove does: the mcap library's reader and mcap-ros2-support's decoder built from
    the ros2msg schema text in the file (not rig's reader), for every message of every channel."""
    from mcap_ros2.decoder import DecoderFactory
    path, _, result, frames = session
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[i]: n for i, n in summary.statistics.channel_message_counts.items()}
        assert counts[S.TOPIC_TICK] == 1000 and counts[S.TOPIC_TX] + counts[S.TOPIC_RX] == len(frames)
        assert all(summary.schemas[c.schema_id].encoding == "ros2msg" for c in summary.channels.values())
        assert all(c.message_encoding == "cdr" for c in summary.channels.values())
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        by_topic: dict[str, list] = {}
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((message, decoded))
        names = {m.name for m in reader.iter_metadata()}
        attachments = {a.name for a in reader.iter_attachments()}
    assert names == {S.META_SESSION, S.META_CONFIG, S.META_RESULT}
    assert attachments == {"configs/control.yaml", "configs/rig.yaml", "configs/can.yaml", "configs/sim.yaml"}
    ticks = [d for _, d in by_topic[S.TOPIC_TICK]]
    assert [t.k for t in ticks] == list(range(1000))
    for name in TICK_FIELDS:                   # /loop/state.<field>, what the Plot panel plots
        got = np.array([getattr(t, name) for t in ticks], dtype=TICK_FIELDS[name])
        assert np.array_equal(got, _logged(result, name), equal_nan=True), name
    # frames: tx and rx in file order, each with the logged id and payload
    decoded = []
    for topic in (S.TOPIC_TX, S.TOPIC_RX):
        for m, d in by_topic[topic]:
            assert d.len <= 8 and bytes(d.data[d.len:]) == bytes(8 - d.len)
            decoded.append((m.log_time, m.sequence, topic == S.TOPIC_TX, d.id, bytes(d.data[:d.len])))
    assert sorted(x[2:] for x in decoded) == sorted(frames)
    events = [d for _, d in by_topic[S.TOPIC_EVENT]]
    assert [e.kind for e in events] == ["boot_up", "boot_up", "start", "stop"]
    assert json.loads(events[-1].data)["reason"] == "completed"


def test_the_mcap_library_validates_the_chunk_and_data_section_crcs(session) -> None:
    """An independent check of the CRCs rig writes (DataEnd's was 0 before format 2)."""
    import io
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import CRCValidationError, StreamReader
    path = session[0]
    with open(path, "rb") as f:
        records = list(StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records)
    assert next(r for r in records if isinstance(r, DataEnd)).data_section_crc != 0
    assert next(r for r in records if isinstance(r, Footer)).summary_crc != 0
    damaged = bytearray(path.read_bytes())
    damaged[500] ^= 1                                  # inside the metadata: no chunk CRC covers it
    with pytest.raises(CRCValidationError, match="DataEnd"):
        list(StreamReader(io.BytesIO(bytes(damaged)), skip_magic=False, validate_crcs=True).records)


def test_log_times_are_monotonic_and_causal(session) -> None:
    """Lockstep: every channel's log times never decrease and are the simulated timeline; a
    SYNC's encoder answer is stamped neither before the SYNC in log time nor in bus time."""
    path, cfg, _, _ = session
    s = load_session(path, frames=True)
    start = int(s.meta["start_ns"])
    for tx in (True, False):
        logs = np.array([f.log_time for f in s.frames if f.tx is tx])
        assert (np.diff(logs) >= 0).all()
        assert ((logs - start) % 1_000_000 == 0).all()
        bus = np.array([f.timestamp for f in s.frames if f.tx is tx])
        assert (np.diff(bus) >= 0).all()
    sync_id = cfg.layout.sync.cob_id
    enc_id = cfg.layout.codecs["encoder_position"].cob_id
    last_sync = None
    answered = 0
    for f in s.frames:
        if f.tx and f.arbitration_id == sync_id:
            last_sync = f
        elif not f.tx and f.arbitration_id == enc_id:
            assert f.log_time >= last_sync.log_time and f.timestamp >= last_sync.timestamp
            assert f.data[4] == last_sync.data[0]          # the answer echoes this SYNC's counter
            answered += 1
    assert answered == 1000


def test_mcap_plugin_reader_yields_the_frames(session) -> None:
    path, _, _, frames = session
    with McapReader(str(path)) as reader:
        msgs = list(reader)
    assert [(not m.is_rx, m.arbitration_id, bytes(m.data)) for m in msgs] == frames


def test_pyproject_registers_the_mcap_plugin() -> None:
    import importlib
    from can.io.generic import MessageReader, MessageWriter
    eps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"]
    for group, base in (("can.io.message_writer", MessageWriter), ("can.io.message_reader", MessageReader)):
        module, _, attr = eps[group][".mcap"].partition(":")
        assert issubclass(getattr(importlib.import_module(module), attr), base)


def _plugin_installed() -> bool:
    from importlib.metadata import entry_points
    return any(ep.name == ".mcap" for ep in entry_points(group="can.io.message_reader"))


@pytest.mark.skipif(not _plugin_installed(), reason="rig is not installed (pip install -e .): "
                                                    "python-can finds plugins through entry points")
def test_can_logreader_and_logger_use_the_plugin(session, tmp_path) -> None:
    path, _, _, frames = session
    with can.LogReader(str(path)) as reader:
        assert isinstance(reader, McapReader)
        assert [(not m.is_rx, m.arbitration_id, bytes(m.data)) for m in reader] == frames
    # can.Logger (what python -m can.logger -f x.mcap uses) writes a log rig reads back
    log = tmp_path / "log.mcap"
    sent = [can.Message(arbitration_id=0x190 + i % 3, data=bytes([i % 256, 1, 2]), is_extended_id=False,
                        timestamp=1000.0 + i * 1e-3) for i in range(50)]
    with can.Logger(str(log)) as logger:
        assert isinstance(logger, McapWriter)
        for m in sent:
            logger.on_message_received(m)
    with can.LogReader(str(log)) as reader:
        back = list(reader)
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in back] == \
        [(m.arbitration_id, bytes(m.data), m.timestamp) for m in sent]


def test_plugin_writer_output_is_session_compatible(tmp_path) -> None:
    from rig.session.reader import Frames, read_frames
    log = tmp_path / "log.mcap"
    with McapWriter(str(log)) as w:
        w.on_message_received(can.Message(arbitration_id=0x80, data=b"\x05", is_extended_id=False, timestamp=5.0))
        w.on_message_received(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True, timestamp=6.0,
                                          is_rx=False))
    _, frames = read_frames(log)
    frames = frames.to_list() if isinstance(frames, Frames) else frames
    assert [(f.tx, f.arbitration_id, f.extended, f.data, f.timestamp) for f in frames] == \
        [(False, 0x80, False, b"\x05", 5.0), (True, 0x1ABCDE, True, b"", 6.0)]
    with pytest.raises(ValueError):
        McapWriter(str(tmp_path / "x.mcap"), append=True)


def _chunk_ends(path: Path) -> list[tuple[int, dict[str, int]]]:
    """Independent oracle (the mcap library): each chunk's end offset and its messages per topic."""
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            counts: dict[str, int] = {}
            for r in breakup_chunk(chunk):
                if hasattr(r, "log_time"):
                    counts[topics[r.channel_id]] = counts.get(topics[r.channel_id], 0) + 1
            out.append((ci.chunk_start_offset + ci.chunk_length, counts))
    return out


def test_truncated_session_is_readable_up_to_the_tear(tmp_path) -> None:
    path = tmp_path / "full.mcap"
    # a small chunk size gives many chunks, as a long real-clock session has
    _, result, frames = record_session(path, duration=2.0, chunk_size=16 * 1024)
    full = load_session(path, frames=True)
    chunks = _chunk_ends(path)
    assert len(chunks) > 10
    data = path.read_bytes()
    last_n = -1
    for fraction in (0.1, 0.35, 0.6, 0.85, 0.999):
        cut = int(len(data) * fraction)
        torn = tmp_path / f"torn_{fraction}.mcap"
        torn.write_bytes(data[:cut])
        s = load_session(torn, frames=True)
        assert not s.complete and s.tear
        # everything in the chunks that end before the tear is there ...
        expect = {t: sum(c.get(t, 0) for end, c in chunks if end <= cut)
                  for t in (S.TOPIC_TICK, S.TOPIC_TX, S.TOPIC_RX)}
        assert s.n == expect[S.TOPIC_TICK]
        assert sum(f.tx for f in s.frames) == expect[S.TOPIC_TX]
        assert sum(not f.tx for f in s.frames) == expect[S.TOPIC_RX]
        # ... and it is exactly the start of the complete session
        for name in TICK_FIELDS:
            assert np.array_equal(s.ticks[name], full.ticks[name][:s.n], equal_nan=True), name
        assert s.frames == full.frames[:len(s.frames)]
        assert s.n >= last_n
        last_n = s.n
    assert last_n > 1000


def _wait_for(predicate, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError("condition not reached in time")
        time.sleep(0.02)


def _rig_subprocess(out: Path, duration: float) -> subprocess.Popen:
    """`rig run` in its own process group (as a shell job), so signals can go to the whole group."""
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen([sys.executable, "-m", "rig.cli", "run", "--clock", "sim", "--duration", str(duration),
                             "--sensing", "zoh", "--quiet", "--out", str(out),
                             "--set", "direction_check.enabled=false"],      # the loop's ticks from SYNC 1
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=out.parent,
                            start_new_session=True)


def _kill_group(proc: subprocess.Popen) -> None:
    """Leave nothing running (the group may already be gone)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait(timeout=30)


def _is_prefix_of_a_rerun(s) -> None:
    """What was read is the killed run's true beginning: a lockstep run is deterministic."""
    cfg = lockstep_config(duration=s.n * 1e-3, scheme="zoh")
    again = execute(cfg, None, quiet=True)
    for name in ("theta_d", "theta_raw", "sensed", "v_a", "error"):
        assert np.array_equal(s.ticks[name], again.records[name][:s.n], equal_nan=True), name


def _finished(path: Path) -> bool:
    if not path.exists():
        return False
    with open(path, "rb") as f:
        f.seek(-8, os.SEEK_END)
        return f.read(8) == b"\x89MCAP0\r\n"


def _in_progress(out: Path) -> Path | None:
    """The session file being written for ``out``: under rig.output's temporary name beside it
    until the writer finishes and renames it."""
    found = sorted(out.parent.glob(f".{out.name}.tmp-*"))
    assert len(found) <= 1, found
    return found[0] if found else None


def _ticks_on_disk(out: Path) -> bool:
    """The file being written already holds complete chunks with tick rows (read tear-tolerantly,
    as after a crash)."""
    tmp = _in_progress(out)
    if tmp is None or not tmp.exists() or tmp.stat().st_size < 100_000:
        return False
    try:
        return load_session(tmp).n > 0
    except Exception:
        return False


def _children(pid: int) -> list[int]:
    with open(f"/proc/{pid}/task/{pid}/children") as f:
        return [int(c) for c in f.read().split()]


def _shm_names() -> set[str]:
    return {n for n in os.listdir("/dev/shm") if "rig" in n} if os.path.isdir("/dev/shm") else set()


def test_writer_process_finishes_the_file_of_a_killed_rig(tmp_path) -> None:
    out = tmp_path / "killed.mcap"
    shm_before = _shm_names()
    proc = _rig_subprocess(out, 600.0)
    try:
        _wait_for(lambda: _ticks_on_disk(out))                             # some tick chunks are on disk
        writer_pid = None
        if os.path.exists(f"/proc/{proc.pid}/task/{proc.pid}/children"):
            (writer_pid,) = _children(proc.pid)
            with open(f"/proc/{writer_pid}/maps") as f:
                maps = f.read()
            # the shared memory is anonymous (memfd): no name in /dev/shm that a kill could leave behind
            assert "/memfd:rig-session " in maps and "/memfd:rig-session-ticks " in maps
        proc.send_signal(signal.SIGKILL)                                   # the rig only, not its writer
        proc.wait(timeout=30)
        _wait_for(lambda: _finished(out))          # the orphaned writer process drains and finishes
        if writer_pid is not None:
            _wait_for(lambda: not os.path.exists(f"/proc/{writer_pid}") or
                      open(f"/proc/{writer_pid}/stat").read().split(")")[-1].split()[0] == "Z")
    finally:
        _kill_group(proc)
    assert _shm_names() == shm_before
    assert _in_progress(out) is None                 # renamed by the writer process: no temporary file left
    s = load_session(out, frames=True)
    assert s.complete and s.tear is None and s.n > 0
    assert s.result["reason"].startswith("unknown: the rig process ended")
    # nothing the killed rig stored is lost: a row for every tick whose SYNC is in the file, but the
    # one in progress at the kill (its row not yet complete)
    syncs = sum(1 for f in s.frames if f.tx and f.name == "sync")
    assert syncs - 1 <= s.n <= syncs, (syncs, s.n)
    assert s.result["dropped"] == "0" and s.result["events_dropped"] == "0"
    _is_prefix_of_a_rerun(s)


def test_session_of_a_killed_process_group_stays_readable(tmp_path) -> None:
    out = tmp_path / "torn.mcap"
    proc = _rig_subprocess(out, 600.0)
    try:
        _wait_for(lambda: _ticks_on_disk(out))
        os.killpg(proc.pid, signal.SIGKILL)                                # rig and writer alike
        proc.wait(timeout=30)
    finally:
        _kill_group(proc)
    # nobody was left to rename it: the torn file stays under its temporary name, never under out
    assert not out.exists()
    s = load_session(_in_progress(out))
    assert not s.complete and s.tear and s.result is None and s.n > 0
    _is_prefix_of_a_rerun(s)


def test_ctrl_c_finishes_the_file(tmp_path) -> None:
    out = tmp_path / "interrupted.mcap"
    proc = _rig_subprocess(out, 600.0)
    try:
        _wait_for(lambda: (tmp := _in_progress(out)) is not None and tmp.exists() and tmp.stat().st_size > 200_000)
        os.killpg(proc.pid, signal.SIGINT)         # what a terminal's Ctrl-C does: the whole group
        stdout, _ = proc.communicate(timeout=60)
    finally:
        _kill_group(proc)
    assert proc.returncode == EXIT_INTERRUPTED
    assert b"interrupted (Ctrl-C)" in stdout and b"session: " in stdout
    assert _in_progress(out) is None
    s = load_session(out)
    assert s.complete and s.tear is None
    assert s.result["reason"] == "interrupted (Ctrl-C)" and int(s.result["ticks"]) == s.n > 0
    assert s.events[-1]["kind"] == "stop"


def test_frame_ring_wraps_in_order_and_counts_what_it_drops(tmp_path) -> None:
    from rig.config.load import load_config
    cfg = load_config().replace(loop={"clock": "real", "duration": 0.1})    # real clock: a full ring drops
    w = SessionWriter(tmp_path / "ring.mcap", cfg, poll=3600.0, ring_frames=8)   # its process stays asleep
    # the writer process's reader, here over the same shared memory
    feed = SharedFeed(w._layout, w._block, w._tick_block)
    try:
        def push(ids):
            for i in ids:
                w.frame(can.Message(arbitration_id=i, data=bytes([i % 256] * (i % 9)), is_extended_id=i > 0x7FF,
                                    is_remote_frame=False, timestamp=float(i)), tx=bool(i % 2))

        def take():
            recs = [r for frames, _, _, _ in feed.take("run", piece=1 << 30)
                    for r in S.FRAME_RECORD.iter_unpack(frames)]
            # a received frame keeps its bus timestamp; a sent one is stamped with the send time
            return [(cob, bool(flags & S.F_TX), bool(flags & S.F_EXT), data[:n], None if flags & S.F_TX else ts)
                    for _, ts, cob, flags, _, n, _, data in recs]

        def expect(ids):
            return [(i, bool(i % 2), i > 0x7FF, bytes([i % 256] * (i % 9)), None if i % 2 else float(i))
                    for i in ids]
        push(range(1, 6))
        assert take() == expect(range(1, 6))
        push(range(6, 12))                                  # wraps around the end of the ring
        assert take() == expect(range(6, 12))
        push([0x1234567, 0x10, 0x20])
        assert take() == expect([0x1234567, 0x10, 0x20]) and w.dropped == 0
        push(range(100, 109))                               # one more than the ring holds
        assert w.dropped == 1 and take() == expect(range(100, 108))
        assert feed.counts()["dropped"] == "1"              # a killed rig's file would say so too
    finally:
        w.close()
    assert load_session(tmp_path / "ring.mcap").result["dropped"] == "1"


def test_lockstep_waits_for_a_full_ring_and_loses_nothing(tmp_path) -> None:
    # an 8-frame ring is full within every tick: the lockstep loop waits for the feeder each time
    cfg, result, frames = record_session(tmp_path / "tiny.mcap", duration=0.3, ring_frames=8, poll=0.001)
    s = load_session(tmp_path / "tiny.mcap", frames=True)
    assert s.result["dropped"] == "0" and s.n == 300
    assert [(f.tx, f.arbitration_id, f.data) for f in s.frames] == frames
    for name in TICK_FIELDS:
        assert np.array_equal(s.ticks[name], _logged(result, name), equal_nan=True), name


def test_event_ring_waits_in_lockstep_and_counts_drops_in_real_time(tmp_path) -> None:
    from rig.config.load import load_config
    # lockstep: a 256-byte event ring holds two or three events; each further one waits for the writer
    cfg = load_config().replace(loop={"clock": "sim", "duration": 0.1})
    w = SessionWriter(tmp_path / "ev.mcap", cfg, poll=0.001, event_bytes=256)
    try:
        for i in range(200):
            w.event(i * 1e-3, "probe", i=i, text="x" * (i % 7))
        w.event(0.5, "huge", text="y" * 1000)           # larger than the whole ring: dropped, no wait
    finally:
        w.close()
    s = load_session(tmp_path / "ev.mcap")
    assert [(e["kind"], e["data"]["i"], e["data"]["text"]) for e in s.events] == [("probe", i, "x" * (i % 7)) for i in range(200)]
    assert w.events_dropped == 1 and s.result["events_dropped"] == "1"
    # real clock: a full ring drops (never waits), and counts it
    cfg = load_config().replace(loop={"clock": "real", "duration": 0.1})
    w = SessionWriter(tmp_path / "ev_real.mcap", cfg, poll=3600.0, event_bytes=256)   # its process stays asleep
    try:
        for i in range(50):
            w.event(i * 1e-3, "probe", i=i)
        kept = 50 - w.events_dropped
        assert 0 < kept < 50
        feed = SharedFeed(w._layout, w._block, w._tick_block)
        assert [e[3]["i"] for _, events, _, _ in feed.take("run") for e in events] == list(range(kept))
        w.event(0.1, "probe", i=50)                      # room again
        assert w.events_dropped == 50 - kept
    finally:
        w.close()
    s = load_session(tmp_path / "ev_real.mcap")
    assert [e["data"]["i"] for e in s.events] == [50]      # the rest were taken above, by the test
    assert s.result["events_dropped"] == str(50 - kept)


def test_a_dead_writer_process_never_stalls_the_loop(tmp_path) -> None:
    # lockstep waits for a full ring only while the writer process lives
    cfg = lockstep_config(duration=0.3, scheme="foh")
    w = SessionWriter(tmp_path / "dead.mcap", cfg, ring_frames=8)
    w._proc.kill()
    w._proc.wait()
    try:
        result = execute(cfg, None, quiet=True, sink=w)
    finally:
        w.close()
    assert result.exit_code == EXIT_OK and result.counters.ticks == 300
    assert w.dropped > 0 and w.error is not None and w.error.startswith("session writer process lost")


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux-only")
def test_real_clock_writer_process_runs_at_idle_priority(tmp_path) -> None:
    from rig.config.load import load_config
    for clock, policy in (("real", os.SCHED_IDLE), ("sim", os.SCHED_OTHER)):
        cfg = load_config().replace(loop={"clock": clock, "duration": 0.1})
        w = SessionWriter(tmp_path / f"{clock}.mcap", cfg)
        try:
            assert os.sched_getscheduler(w._proc.pid) == policy, clock
        finally:
            w.close()
        assert load_session(tmp_path / f"{clock}.mcap").complete


def test_plugin_round_trips_fd_remote_and_error_frames_in_order(tmp_path) -> None:
    """Classic and CAN FD frames (own channels, /can/fd/*) interleaved keep their file order."""
    log = tmp_path / "fd.mcap"
    sent = [can.Message(arbitration_id=0x123, data=bytes(range(i % 9)), is_extended_id=False, timestamp=10.0 + i)
            for i in range(20)]
    sent += [can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                         is_extended_id=True, timestamp=40.0),
             can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=8, timestamp=41.0, is_rx=False),
             can.Message(arbitration_id=0x20000080, is_error_frame=True, data=bytes(8), timestamp=42.0),
             can.Message(arbitration_id=0x10, data=bytes(12), is_fd=True, error_state_indicator=True, timestamp=43.0),
             can.Message(arbitration_id=0x11, data=b"\x01", timestamp=44.0)]
    with can.Logger(str(log)) as logger:
        for m in sent:
            logger.on_message_received(m)
    with can.LogReader(str(log)) as reader:
        back = list(reader)
    fields = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
              "bitrate_switch", "error_state_indicator", "dlc", "is_rx")
    assert [tuple(getattr(m, f) for f in fields) + (bytes(m.data),) for m in back] == \
        [tuple(getattr(m, f) for f in fields) + (bytes(m.data),) for m in sent]


def test_the_writers_tap_logs_what_tappedbus_and_frame_log(tmp_path) -> None:
    """The session writer's own tap (WriterTap: the frame store inside send/recv) writes the same
    frames — ids, flags, lengths, data, direction, log times, order — and ticks as the generic
    TappedBus + SessionWriter.frame path (a sink without a tap) does."""
    cfg = lockstep_config(0.5)
    tables = []
    for name, wrap in (("tap", lambda w: w), ("tee", Tee)):
        path = tmp_path / f"{name}.mcap"
        writer = SessionWriter(path, cfg)
        result = execute(cfg, None, quiet=True, sink=wrap(writer))
        writer.close()
        assert result.exit_code == EXIT_OK and writer.error is None
        s = load_session(path, frames=True)
        cols = {k: v for k, v in s.frame_table.columns.items() if k != "timestamp"}
        cols["log"] = cols["log"] - s.frame_table.columns["log"][0]
        ticks = {k: v for k, v in s.ticks.items() if k not in ("lateness", "latency", "cpu")}
        tables.append((cols, s.frame_table.data, ticks))
    (a, da, ta), (b, db, tb) = tables
    assert len(a["id"]) > 2500 and set(a) == set(b)
    assert all(np.array_equal(a[k], b[k]) for k in a) and np.array_equal(da, db)
    assert all(np.array_equal(ta[k], tb[k], equal_nan=ta[k].dtype.kind == "f") for k in ta)


def test_session_rewrite_tool_reproduces_every_field(session, tmp_path) -> None:
    # benchmarks/session_rewrite.py (the load-independent size comparison of two writers) feeds a
    # recorded session to the writer again: what it writes must be the same session
    path, cfg, result, frames = session
    out = tmp_path / "again.mcap"
    tool = REPO / "benchmarks" / "session_rewrite.py"
    done = subprocess.run([sys.executable, str(tool), str(path), str(out)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    a, b = load_session(path, frames=True), load_session(out, frames=True)
    assert b.complete and not b.damage and b.n == a.n == 1000
    for name in S.TICK_KEYS:
        assert np.array_equal(a.ticks[name], b.ticks[name], equal_nan=True), name
    for name, col in a.frame_table.columns.items():
        assert np.array_equal(col, b.frame_table.columns[name]), name
    assert np.array_equal(a.frame_table.data, b.frame_table.data)
    assert [(e["kind"], e["t"]) for e in a.events] == [(e["kind"], e["t"]) for e in b.events]


def test_writer_process_runs_this_rig_whatever_the_working_directory(tmp_path, monkeypatch) -> None:
    # `python -m` puts the working directory first on sys.path: a `rig/` there (another
    # checkout) used to become the writer process's rig. This one cannot even be imported.
    (tmp_path / "rig").mkdir()
    (tmp_path / "rig" / "__init__.py").write_text("raise ImportError('the rig of the working directory')\n")
    monkeypatch.chdir(tmp_path)
    cfg, result, frames = record_session(tmp_path / "cwd.mcap", duration=0.1)
    s = load_session(tmp_path / "cwd.mcap", frames=True)
    assert s.complete and s.n == 100 and len(s.frames) == len(frames)


def test_real_clock_compression_decodes_through_the_mcap_library(session, tmp_path) -> None:
    # the real-clock chunks (zstd btopt, explicit parameters, streamed) are plain zstd frames:
    # the session's records written with them read back through mcap's own reader and decoder
    import io
    from mcap_ros2.decoder import DecoderFactory
    from rig.session.mcapfile import REALTIME_GROUP_LEVELS, McapFile, scan
    path = session[0]
    sc = scan(str(path))
    buf = io.BytesIO()
    m = McapFile(buf, S.PROFILE, chunk_size=1 << 18, group_levels=REALTIME_GROUP_LEVELS)
    for sid, sch in sc.schemas.items():
        assert m.add_schema(sch.name, sch.encoding, sch.data) == sid
    for cid, ch in sc.channels.items():
        assert m.add_channel(ch.topic, ch.message_encoding, ch.schema_id) == cid
    counts: dict[str, int] = {}
    for b in sc.blocks:
        topic = sc.topic(b.first_channel)
        group = "ticks" if topic == S.TOPIC_TICK else "events" if topic == S.TOPIC_EVENT else "frames"
        data = bytes(b.data)
        per = {}
        pos = 0
        while pos < len(data):                      # count the block's messages per channel
            length = int.from_bytes(data[pos + 1:pos + 9], "little")
            ch = int.from_bytes(data[pos + 9:pos + 11], "little")
            per[ch] = per.get(ch, 0) + 1
            pos += 9 + length
        for ch, k in per.items():
            counts[sc.topic(ch)] = counts.get(sc.topic(ch), 0) + k
        m.add_records(group, data, per, 0, 1)
    m.finish()
    buf.seek(0)
    reader = make_reader(buf, decoder_factories=[DecoderFactory()])
    decoded: dict[str, int] = {}
    for _, channel, _, msg in reader.iter_decoded_messages(log_time_order=False):
        decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
    assert decoded == counts and counts[S.TOPIC_TICK] == 1000


def test_a_finish_that_fails_still_leaves_what_was_written_on_disk(tmp_path) -> None:
    # the writer process leaves by os._exit (no interpreter teardown to flush a file object's
    # buffer), so SessionFile.finish must close its file even when finishing the MCAP fails
    from rig.session.writer_proc import SessionFile

    class FullDisk:
        def add_metadata(self, name, data) -> None:
            pass

        def finish(self) -> None:
            raise OSError(28, "No space left on device")

    out = SessionFile.__new__(SessionFile)
    out.file = open(tmp_path / "s.mcap", "wb")
    out.file.write(b"the chunks so far")        # still in the file object's buffer
    out.mcap = FullDisk()
    with pytest.raises(OSError):
        out.finish({})
    assert out.file.closed
    assert (tmp_path / "s.mcap").read_bytes() == b"the chunks so far"
