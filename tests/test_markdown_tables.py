"""Every Markdown table rig writes (study.md, report.md) is well-formed: each row has as many cells
as the header and the delimiter row, counting cells the way a Markdown renderer splits them
(on every pipe that is not escaped as \\|). Also the report's DFT pairing rules."""
from __future__ import annotations

import re
import pytest

from rig.cli import main
from tests.helpers import config_dir_copy
from tests.test_session import record_session

DELIMITER_CELL = re.compile(r"^\s*:?-+:?\s*$")   # GFM: hyphens, optional alignment colons


def split_row(line: str) -> list[str]:
    body = line.strip()
    assert body.startswith("|") and body.endswith("|") and not body.endswith("\\|"), line
    return re.split(r"(?<!\\)\|", body[1:-1])


def tables(text: str) -> list[list[str]]:
    """The Markdown tables of a document: runs of lines starting with '|'."""
    out: list[list[str]] = []
    block: list[str] = []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            block.append(line)
        elif block:
            out.append(block)
            block = []
    return out


def check_tables(text: str, where: str) -> int:
    found = tables(text)
    for block in found:
        assert len(block) >= 2, f"{where}: a table without a delimiter row: {block[0]}"
        header, delim = split_row(block[0]), split_row(block[1])
        assert all(DELIMITER_CELL.match(c) for c in delim), f"{where}: second row is no delimiter: {block[1]}"
        assert len(header) == len(delim), f"{where}: header has {len(header)} cells, delimiter {len(delim)}: {block[0]}"
        for row in block[2:]:
            assert len(split_row(row)) == len(header), \
                f"{where}: row has {len(split_row(row))} cells, header {len(header)}: {row}"
    return len(found)


def test_the_check_catches_an_unescaped_pipe() -> None:
    bad = "| hold | |H| |\n|---|---|\n| ZOH | 1 |\n"
    with pytest.raises(AssertionError, match="header has 4 cells, delimiter 2"):
        check_tables(bad, "bad")
    assert check_tables(bad.replace("|H|", "\\|H\\|"), "good") == 1


def test_every_table_in_study_md(tmp_path, capsys, monkeypatch) -> None:
    from rig.study import figures
    titles: dict[str, str] = {}
    real = figures.fig8_png

    def spy(path, comparisons, reference, title, **kw):
        titles[path.name] = title
        return real(path, comparisons, reference, title, **kw)
    monkeypatch.setattr(figures, "fig8_png", spy)
    d = config_dir_copy(tmp_path, control={"loop": {"duration": 1.5, "settle_time": 1.0}})
    out = tmp_path / "study"
    assert main(["study", "--config", str(d), "--out", str(out), "--sweep-duration", "1.5", "--jobs", "2"]) == 0
    capsys.readouterr()
    # the two Fig. 8 pictures say what differs between them: where the filter and differentiator sit
    assert set(titles) == {"fig8.png", "fig8_angle.png"}
    assert "on the tracking error" in titles["fig8.png"] and "on the angle" in titles["fig8_angle.png"]
    text = (out / "study.md").read_text()
    assert "\\|H\\|" in text and "\\|u\\| max V" in text
    n = check_tables(text, "study.md")
    assert n >= 12, f"only {n} tables in study.md"     # Fig. 3, Table 2 (+2), margins (2), Table 3, Fig. 8, sweeps (3), summary


@pytest.fixture(scope="module")
def mixed_sessions(tmp_path_factory):
    """zoh and foh of 2.5 s, a zoh of 3 s (no partner of its duration) and a kalman run."""
    d = tmp_path_factory.mktemp("mixed")
    paths = []
    for name, scheme, duration in (("a_zoh", "zoh", 2.5), ("b_foh", "foh", 2.5), ("c_zoh", "zoh", 3.0),
                                   ("d_kalman", "kalman", 2.5)):
        record_session(d / f"{name}.mcap", duration=duration, scheme=scheme)
        paths.append(d / f"{name}.mcap")
    return paths


def test_report_pairs_only_like_sessions_and_lists_the_rest(mixed_sessions, tmp_path, capsys) -> None:
    out = tmp_path / "rep"
    assert main(["report", *map(str, mixed_sessions), "-o", str(out)]) == 0
    capsys.readouterr()
    text = (out / "report.md").read_text()
    assert check_tables(text, "report.md") == 1
    dft = text.split("## DFT")[1].split("## Time plots")[0]
    pairs = [line for line in dft.splitlines() if line.startswith("- **")]
    assert pairs == [next(line for line in pairs if "**a_zoh** (zoh) vs **b_foh** (foh), sim clock, embedded, 2.5 s" in line)]
    assert "- c_zoh (zoh): no foh session with the same clock, device and duration (sim clock, embedded, 3 s)" in dft
    assert "- d_kalman (kalman): kalman is not one of the ZOH/FOH pairs" in dft
    assert dft.count("about 40 %") == 1
    assert f"`rig report {' '.join(map(str, mixed_sessions))} -o {out}`" in text


def test_report_without_a_like_pair_draws_no_dft(mixed_sessions, tmp_path, capsys) -> None:
    out = tmp_path / "rep"
    assert main(["report", str(mixed_sessions[1]), str(mixed_sessions[2]), "-o", str(out)]) == 0
    capsys.readouterr()
    text = (out / "report.md").read_text()
    assert "no DFT figure" in text and not (out / "fig8_dft.png").exists()
    assert "- b_foh (foh): no zoh session with the same clock, device and duration" in text
    assert "- c_zoh (zoh): no foh session" in text
    check_tables(text, "report.md")


def test_equal_file_names_in_two_folders_are_told_apart(mixed_sessions, tmp_path, capsys) -> None:
    import shutil
    for sub in ("x", "y"):
        (tmp_path / sub).mkdir()
        shutil.copy(mixed_sessions[0], tmp_path / sub / "s.mcap")
    out = tmp_path / "rep"
    assert main(["report", str(tmp_path / "x" / "s.mcap"), str(tmp_path / "y" / "s.mcap"), "-o", str(out)]) == 0
    capsys.readouterr()
    text = (out / "report.md").read_text()
    assert "| x/s | zoh |" in text and "| y/s | zoh |" in text

