"""``rig report SESSION.mcap… [-o DIR]``: report.md with a Table 4-style table, Fig. 8-style DFT
and time plots, computed from the session files alone."""
from __future__ import annotations

import argparse
from pathlib import Path

from rig.session.reader import SessionError, load_session


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("sessions", type=Path, nargs="+", metavar="SESSION.mcap")
    p.add_argument("-o", "--out", type=Path, default=Path("reports"), metavar="DIR",
                   help="directory for report.md and its figures (default: reports/)")
    p.add_argument("--force", action="store_true",
                   help="replace an earlier report in DIR (never a session file given)")


def main(args: argparse.Namespace) -> int:
    """Exit 0 (a damaged or torn file is reported with what is intact, and said so in one line);
    1 when a file could not be read at all (the report holds the rest); 2 when no file could be
    read, or DIR is refused (rig.output's rule)."""
    import sys
    from rig.cli import UserError
    from rig.output import check_folder
    from rig.session.conditions import damage_line
    from rig.session.report import OUTPUTS, write_report
    check_folder(args.out, "-o", OUTPUTS, args.force, args.sessions)   # before reading any session
    sessions, unreadable = [], 0
    for p in args.sessions:
        try:
            s = load_session(p)
        except SessionError as exc:
            if len(args.sessions) == 1:
                raise UserError(str(exc)) from None
            print(f"rig: {exc} (left out of the report)", file=sys.stderr)
            unreadable += 1
            continue
        line = damage_line(s)
        if line:
            print(f"rig: {line}", file=sys.stderr)
        sessions.append(s)
    if not sessions:
        raise UserError("no session could be read: no report written")
    path = write_report(sessions, args.out, args.force)
    print_table(path)
    print(f"report: {path}")
    return 1 if unreadable else 0


def print_table(report: Path) -> None:
    """The report's table, as the terminal's summary."""
    lines = report.read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| session"))
    for line in lines[start:]:
        if not line.startswith("|"):
            break
        print(line)
