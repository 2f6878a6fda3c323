"""Damaged, torn, foreign and old session files: said so with where, never a traceback, never
a silent wrong result (issue 11); old JSON sessions still read and re-run (issue 12)."""
from __future__ import annotations

import json
import random
import shutil
import struct
import zlib
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.cli import main
from rig.session import schema as S
from rig.session.canio import McapReader
from rig.session.damage import DAMAGE, check, check_commands, layout
from rig.session.reader import load_session
from tests.test_session import record_session

REPO = Path(__file__).resolve().parents[1]
OLD_JSON = REPO / "tests" / "data" / "json_session_v1_foh.mcap"    # written by the format-1 (JSON) code


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A 0.3 s lockstep session in small chunks (many chunks of each group)."""
    path = tmp_path_factory.mktemp("small") / "s.mcap"
    record_session(path, duration=0.3, chunk_size=8 * 1024)
    return path, load_session(path, frames=True)


def _damaged(tmp_path: Path, data: bytes, name: str = "d.mcap") -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_data_section_crc_is_written_and_checked(small) -> None:
    path, s = small
    data = path.read_bytes()
    assert s.complete and not s.damage
    footer = struct.unpack_from("<BQQQI", data, len(data) - 8 - 29)
    de = footer[2] - 13
    op, _, crc = struct.unpack_from("<BQI", data, de)
    assert op == 0x0F and crc == zlib.crc32(data[:de]) != 0


def test_flipped_chunk_opcode_is_damage_with_where(small, tmp_path) -> None:
    path, _ = small
    data = bytearray(path.read_bytes())
    off = layout(bytes(data)).chunks[3][0]
    data[off] = 0x42
    s = load_session(_damaged(tmp_path, bytes(data)), frames=True)
    assert not s.complete and s.damage and f"byte {off}: unknown record opcode 0x42" in s.tear


@pytest.mark.parametrize("damage", ["chunk removed", "chunk duplicated"])
def test_missing_or_duplicated_chunk_is_damage_never_complete(small, tmp_path, damage) -> None:
    path, original = small
    data = path.read_bytes()
    lay = layout(data)
    off, n = lay.chunks[2]
    bad = data[:off] + data[off + n:] if damage == "chunk removed" else data[:off + n] + data[off:off + n] + data[off + n:]
    s = load_session(_damaged(tmp_path, bad), frames=True)
    assert not s.complete and s.tear.startswith("damaged: byte ")
    assert any(("missing" in d or "again" in d or "chunk index" in d) for d in s.damage)
    # what it read is the original's beginning, nothing after the damage
    assert s.frames == original.frames[:len(s.frames)] and s.n <= original.n
    assert check(_damaged(tmp_path, bad, "c.mcap"), original).startswith("handled")


def test_torn_file_says_torn_and_where_in_every_command(small, tmp_path, capsys) -> None:
    path, _ = small
    data = path.read_bytes()
    torn = _damaged(tmp_path, data[:int(len(data) * 0.9)], "torn.mcap")
    assert main(["report", str(torn), "-o", str(tmp_path / "r")]) == 0
    assert "torn" in (tmp_path / "r" / "report.md").read_text()
    code = main(["replay", str(torn), "--sensing", "all"])
    out = capsys.readouterr()
    assert code in (0, 2) and "torn: " in out.err and "byte" in out.err
    assert main(["replay", str(torn), "--rerun"]) == 1
    out = capsys.readouterr()
    assert "torn: " in out.out and "identical to the re-run's start" in out.out
    with pytest.raises(ValueError, match=r"torn\.mcap: torn: .*byte"):
        for _ in can.LogReader(str(torn)):
            pass
    # torn before the first tick chunk: no tick rows, one line, exit 2 (was an IndexError)
    head = _damaged(tmp_path, data[:layout(data).chunks[0][0] + 10], "head.mcap")
    assert main(["replay", str(head), "--sensing", "all"]) == 2
    err = capsys.readouterr().err
    assert "no tick rows" in err and err.count("\n") == 2      # the torn note, the error


@pytest.mark.parametrize("content", [b"", b"\x89PNG\r\n\x1a\n" + bytes(100), bytes(range(256)) * 8,
                                     b"just some text\n"], ids=["empty", "png", "random", "text"])
def test_plugin_reader_refuses_a_file_that_is_not_mcap(tmp_path, content) -> None:
    p = _damaged(tmp_path, content, "x.mcap")
    with pytest.raises(ValueError) as e:
        list(McapReader(str(p)))
    assert str(e.value).startswith(str(p)) and "\n" not in str(e.value)


@pytest.mark.parametrize("form", [["--to", "virtual:nosession"], ["--sensing", "all"], ["--rerun"]])
def test_every_replay_form_exits_2_on_a_file_that_is_not_a_session(tmp_path, form, capsys) -> None:
    readme = tmp_path / "README.md"
    shutil.copy(REPO / "README.md", readme)
    assert main(["replay", str(readme), *form]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a rig session" in err


def _foreign(path: Path, topic: str, encoding: str, metadata: dict | None) -> Path:
    """Another writer's MCAP (the mcap library's own Writer) with a /can topic of its own."""
    from mcap.writer import Writer
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone else")
        sid = w.register_schema("other.Frame", "jsonschema" if encoding == "json" else "protobuf", b"{}")
        cid = w.register_channel(topic, encoding, sid)
        if metadata is not None:
            w.add_metadata("session", metadata)
        for i in range(10):
            w.add_message(cid, i, b'{"id": 1}' if encoding == "json" else b"\x08\x01", i, sequence=i)
        w.finish()
    return path


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
def test_foreign_mcap_is_not_a_rig_session_never_a_traceback(tmp_path, encoding, capsys) -> None:
    plain = _foreign(tmp_path / "plain.mcap", S.TOPIC_RX, encoding, None)
    fake = _foreign(tmp_path / "fake.mcap", S.TOPIC_TICK, encoding, {"format": S.FORMAT, "format_version": "1"})
    fake_meta = _foreign(tmp_path / "fake2.mcap", S.TOPIC_TX, encoding, {"format": S.FORMAT, "format_version": "2",
                                                                         "scheme": "zoh"})
    for p in (plain, fake, fake_meta):
        with pytest.raises(ValueError, match="not a rig session"):
            list(can.LogReader(str(p)))
        assert main(["report", str(p), "-o", str(tmp_path / "r")]) == 2
        assert main(["replay", str(p), "--rerun"]) == 2
        assert main(["replay", str(p), "--to", "virtual:foreign"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 3 and err.count("not a rig session") == 3


def test_fake_session_metadata_without_a_config_is_one_line(tmp_path, small, capsys) -> None:
    """A rig file whose config record lacks what a report needs (was KeyError 't')."""
    path, _ = small
    from rig.session.writer_proc import open_session_mcap
    p = tmp_path / "fake.mcap"
    with open(p, "wb") as f:
        m, _ = open_session_mcap(f, 1 << 20)
        m.add_metadata(S.META_SESSION, {"format": S.FORMAT, "format_version": "2"})
        m.add_metadata(S.META_CONFIG, {"resolved": json.dumps({"control": {"loop": {}}})})
        m.finish()
    assert main(["report", str(p), "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has no control.loop.period" in err


def test_old_json_session_reads_reports_and_reruns_bit_identical(tmp_path, capsys) -> None:
    s = load_session(OLD_JSON, frames=True)
    assert s.meta["format_version"] == "1" and s.complete and s.n == 600 and len(s.frames) == 3026
    assert main(["report", str(OLD_JSON), "-o", str(tmp_path / "r")]) == 0
    assert main(["replay", str(OLD_JSON), "--rerun"]) == 0
    assert "identical" in capsys.readouterr().out
    with can.LogReader(str(OLD_JSON)) as r:
        assert [(not m.is_rx, m.arbitration_id, bytes(m.data)) for m in r] == \
            [(f.tx, f.arbitration_id, f.data) for f in s.frames]


def test_run_out_refuses_an_existing_file_unless_force(tmp_path, capsys) -> None:
    out = tmp_path / "s.mcap"
    out.write_bytes(b"precious")
    args = ["run", "--clock", "sim", "--duration", "0.05", "--quiet", "--out", str(out)]
    assert main(args) == 2
    assert "exists" in capsys.readouterr().err and out.read_bytes() == b"precious"
    assert main(args + ["--force"]) == 0
    assert load_session(out).n == 50


@settings(max_examples=200, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(kind=st.sampled_from(sorted(DAMAGE)), seed=st.integers(0, 2 ** 32 - 1))
def test_damaged_sessions_are_reported_or_read_equal(small, tmp_path, kind, seed) -> None:
    """200 corruptions (fixed seed): no traceback, no hang, no silent wrong result."""
    path, original = small
    data = path.read_bytes()
    bad = DAMAGE[kind](data, layout(data), random.Random(seed))
    verdict = check(_damaged(tmp_path, bad, f"{seed}.mcap"), original)
    assert verdict.startswith("handled"), f"{kind} seed {seed}: {verdict}"


@settings(max_examples=10, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(kind=st.sampled_from(sorted(DAMAGE)), seed=st.integers(0, 2 ** 32 - 1))
def test_damaged_sessions_through_every_command(small, tmp_path, kind, seed) -> None:
    """The commands themselves (report, replay --sensing all / --rerun / --to): exit 0, 1 or 2,
    never a traceback; a refusal is one line; an incomplete file is said to be torn or damaged."""
    path, _ = small
    data = path.read_bytes()
    bad = _damaged(tmp_path, DAMAGE[kind](data, layout(data), random.Random(seed)), f"c{seed}.mcap")
    verdict = check_commands(bad, tmp_path / f"r{seed}")
    assert verdict == "handled", f"{kind} seed {seed}: {verdict}"


def test_a_damaged_frame_chunk_is_found_by_a_reader_of_the_ticks_only(small, tmp_path) -> None:
    """The tick reader skips the frame chunks only while the data-section CRC vouches for them."""
    path, original = small
    data = bytearray(path.read_bytes())
    fine = load_session(path)
    assert fine.complete and fine.n == original.n
    from rig.session.mcapfile import scan
    sc = scan(str(path), lambda ch: ch is None or ch.topic == S.TOPIC_TICK)
    assert sc.skipped_chunks > 0                       # the frame chunks were not decompressed
    frame_chunk = next(off for (off, n, *_), b in zip(scan(str(path)).chunk_offsets, scan(str(path)).blocks)
                       if sc.topic(b.first_channel) in (S.TOPIC_TX, S.TOPIC_RX))
    data[frame_chunk + 200] ^= 0x10
    s = load_session(_damaged(tmp_path, bytes(data)))
    assert not s.complete and s.damaged and f"byte {frame_chunk}:" in s.tear
