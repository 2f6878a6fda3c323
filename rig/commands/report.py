"""``rig report SESSION.mcap… [-o DIR]``: report.md with a Table 4-style table, Fig. 8-style DFT
and time plots, computed from the session files alone."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..session.reader import SessionError, load_session


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sessions", type=Path, nargs="+", metavar="SESSION.mcap")
    p.add_argument("-o", "--out", type=Path, default=Path("reports"), metavar="DIR",
                   help="directory for report.md and its figures (default: reports/)")


def main(args: argparse.Namespace) -> int:
    from ..cli import UserError
    from ..session.report import write_report
    try:
        sessions = [load_session(p) for p in args.sessions]
    except SessionError as exc:
        raise UserError(str(exc)) from None
    path = write_report(sessions, args.out)
    print_table(path)
    print(f"report: {path}")
    return 0


def print_table(report: Path) -> None:
    """The report's table, as the terminal's summary."""
    lines = report.read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| session"))
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        print(line)
