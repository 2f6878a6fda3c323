"""Every command in the fenced ``sh`` blocks of README.md and of the docs pages that took over its
details (DOCS below) runs, in that order (README first, then each page top to bottom), in one
temporary folder with the installed entry points (rig, sim-device, python), and exits as the page says.

A command is skipped only if SKIPPED below names it with the reason (CAN hardware, the network,
minutes of benchmark). A fenced command that is neither run nor listed fails the test, and so
does a listed command the README no longer has (the list cannot go stale). Fenced blocks must be
tagged ``sh`` (commands) or ``text`` (output), so no command hides in an untagged block.
"""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_markdown_tables import check_tables

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
# the pages whose commands run after the README's, in this order (a page may use what an earlier one made)
DOCS = [README] + [REPO / "docs" / f"{page}.md" for page in ("sessions", "live", "sweeps", "can", "testing")]

CAN = "needs CAN hardware: a kernel with SocketCAN and vcan0/can0 (tests/socketcan covers it in the vcan VM)"
ROOT_CAN = "needs CAN hardware: changes kernel CAN interfaces as root (.ci/socketcan does it in the vcan VM)"
NETWORK = ("needs the network: pip fetches the build backend and the dependencies from the package index "
           "(tests/test_install.py installs a wheel into a fresh venv offline instead)")
SKIPPED = {
    "python3 -m venv .venv && .venv/bin/pip install . && .venv/bin/rig run --sensing foh": NETWORK,
    "python3 -m venv .venv && .venv/bin/pip install -e '.[test]' && .venv/bin/python -m pytest":
        NETWORK + "; and it is this test suite",
    "rig run --iface vcan0 --sensing foh": CAN,
    "sim-device --iface vcan0": CAN,
    "sim-device --iface vcan0 --drop-tx 0.01 --amp-fault-at 5": CAN,
    "rig experiment table4 --iface can0": CAN,
    "rig replay S.mcap --to vcan0 --speed 2 --frames tx": CAN,
    "sim-device --iface vcan0 --clock sim &": CAN,
    "rig run --iface vcan0 --clock sim --sensing foh": CAN,
    "sudo modprobe vcan": ROOT_CAN,
    "sudo ip link add dev vcan0 type vcan": ROOT_CAN,
    "sudo ip link set vcan0 txqueuelen 1000": ROOT_CAN,
    "sudo ip link set vcan0 up": ROOT_CAN,
    "sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0": ROOT_CAN,
    "sudo ip link add dev vcan1 type vcan && sudo ip link set up vcan1": ROOT_CAN,
    "sudo SOCKETCAN_MODE=direct bash .ci/socketcan": ROOT_CAN + "; and it runs the SocketCAN test set",
    "sudo .venv/bin/python -m pytest -m socketcan tests/ -q -rs": ROOT_CAN + "; and it runs the SocketCAN test set",
    "sudo ip link set can0 down": ROOT_CAN,
    "sudo ip link set can0 type can bitrate 1000000 restart-ms 100": ROOT_CAN,
    "sudo ip link set can0 txqueuelen 100": ROOT_CAN,
    "sudo ip link set can0 up": ROOT_CAN,
    "ip -details -statistics link show can0": CAN,
    "rig run --iface can0 --sensing foh": CAN,
    "python benchmarks/bench.py --json bench.json": "minutes of benchmark (60 s real-time runs, ~6 min)",
    "python benchmarks/bench.py --sessions-only --baseline /tmp/rig-OLD":
        "minutes of benchmark, beside an older checkout the reader makes at /tmp/rig-OLD",
    "python tools/fuzz.py sessions --rounds 2000": "minutes of fuzzing (2000 damaged files, ~4 min on 2 busy cores)",
    "rig run --live 0.0.0.0:8765": "the network: binds every interface (tests/test_live.py serves on loopback)",
    "rig run --clock sim --live --live-wait 60": "waits up to a minute for a Foxglove client (tests/test_live.py "
                                                 "subscribes one)",
    "rig sweep sweep.yaml --out sweeps/filters": "minutes: docs/sweeps.md's sweep file is 80 ten-second lockstep "
                                                 "runs (tests/test_sweep.py plans that file and runs small sweeps)",
    "rig sweep sweep.yaml --out sweeps/filters --jobs 1": "minutes, as above, on one core",
    "rig sweep sweep.yaml --out DIR": "minutes, as above (the sweep file of docs/sweeps.md)",
    "pip install 'rig[ray]'": NETWORK,
    "ray start --head --port 6379": "the network: a Ray cluster head (tests/test_sweep.py runs a local Ray)",
    "ray start --address HEAD:6379": "the network: a Ray cluster node",
    "rig sweep sweep.yaml --out sweeps/big --engine ray --address HEAD:6379": "the network: a Ray cluster",
}
# commands that run until Ctrl-C: started, interrupted once they have made their file, exit 0 expected
UNTIL_INTERRUPTED = {"python -m can.logger -i virtual -c x -f x.mcap": "x.mcap"}
# real-clock runs on a shared machine: a stall can trip a safety stop, which the README documents as
# exit 1 with the reason printed ("a fault stopped the run"); anything else is a failure
REAL_CLOCK = {"rig run --sensing foh", "rig run --live", "rig run --live --live-tune"}
SAFETY_STOP = re.compile(r"wall — (encoder silent|amplifier |angle limit|overrun budget)")


def readme_commands(text: str, where: str = "README.md") -> list[str]:
    """Commands of the ``sh`` blocks (comments and comment lines stripped); every fenced block must
    be sh, text or yaml (a file)."""
    commands, block, tag = [], None, None
    for n, line in enumerate(text.splitlines(), start=1):
        if line.startswith("```"):
            if block is None:
                tag = line[3:].strip()
                assert tag in ("sh", "text", "yaml"), f"{where} line {n}: fenced block tagged {tag!r}, not sh, text or yaml"
                block = []
            else:
                if tag == "sh":
                    commands += block
                block = None
            continue
        if block is not None and tag == "sh":
            cmd = re.sub(r"(^|\s+)#\s.*$", "", line).strip()
            if cmd:
                block.append(cmd)
    assert block is None, f"{where}: an unclosed fenced block"
    return commands


def all_commands() -> list[str]:
    """The commands of every page of DOCS, in order."""
    return [cmd for page in DOCS
            for cmd in readme_commands(page.read_text(encoding="utf-8"), str(page.relative_to(REPO)))]


def test_readme_blocks_are_tagged_and_the_skip_list_is_current() -> None:
    commands = all_commands()
    stale = set(SKIPPED) - set(commands)
    assert not stale, f"SKIPPED names commands the README and its pages no longer have: {sorted(stale)}"
    assert len(commands) > len(SKIPPED) + 10


def _env(tmp: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "CAN_INTERFACE", "CAN_CHANNEL")}
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["HOME"] = str(tmp)                    # no user ~/.canrc
    env["MPLBACKEND"] = "Agg"
    return env


def _until_interrupted(cmd: str, product: Path, tmp: Path) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(["bash", "-c", f"exec {cmd}"], cwd=tmp, env=_env(tmp), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    # the logger has begun once its file holds the MCAP header (the writer flushes it as the last
    # step of its set-up; a file that merely exists may still be inside that set-up, where a Ctrl-C
    # is python-can's logger's own traceback)
    while not (product.exists() and product.stat().st_size > 0) and proc.poll() is None \
            and time.monotonic() < deadline:
        time.sleep(0.05)                       # wait for a condition, not for a time
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _own_live_port(cmd: str) -> str:
    """`--live` alone serves on 127.0.0.1:8765; on a shared machine another run may hold that port,
    so the test gives the command a free loopback port (the command is otherwise the README's)."""
    if not re.search(r"--live(?= |$)(?! \d|[ ]+[\w.]+:\d)", cmd):
        return cmd
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return re.sub(r"--live(?= |$)(?! \d|[ ]+[\w.]+:\d)", f"--live 127.0.0.1:{port}", cmd)


LINK = re.compile(r"\]\(([^)\s]+)\)")


def test_the_readme_is_short_and_its_links_stay_in_the_clone() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250, "README.md: more than 250 lines (details go to docs/)"
    for page in DOCS + sorted((REPO / "docs").glob("*.md")):
        body = page.read_text(encoding="utf-8")
        where = page.relative_to(REPO)
        assert "../shared" not in body, f"{where}: names ../shared, which a clone does not have"
        for target in LINK.findall(body):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            assert (page.parent / target.split("#", 1)[0]).exists(), f"{where}: link to {target}, which is missing"
        check_tables(body, str(where))


def test_the_parser_takes_commands_only_from_sh_blocks() -> None:
    text = "```sh\n# a comment line\nrig gains   # the design\n```\n```text\nrig study\n```\n"
    assert readme_commands(text) == ["rig gains"]
    with pytest.raises(AssertionError, match="x.md line 1: fenced block tagged 'bash'"):
        readme_commands("```bash\nrig gains\n```\n", "x.md")


def test_every_readme_command_runs(tmp_path) -> None:
    commands = all_commands()
    (tmp_path / "tools").symlink_to(REPO / "tools")     # `python tools/...` as from the checkout
    (tmp_path / "benchmarks").symlink_to(REPO / "benchmarks")
    ran, failures = [], []
    for cmd in commands:
        if cmd in SKIPPED:
            continue
        if cmd in UNTIL_INTERRUPTED:
            res = _until_interrupted(cmd, tmp_path / UNTIL_INTERRUPTED[cmd], tmp_path)
        else:
            res = subprocess.run(["bash", "-c", _own_live_port(cmd)], cwd=tmp_path, env=_env(tmp_path),
                                 capture_output=True, text=True, timeout=300)
        ran.append(cmd)
        ok = res.returncode == 0
        if not ok and cmd in REAL_CLOCK and res.returncode == 1:
            ok = bool(SAFETY_STOP.search(res.stdout))      # the documented safety stop, reason printed
        if not ok:
            failures.append(f"`{cmd}`: exit {res.returncode}\n{res.stdout[-1500:]}\n{res.stderr[-1500:]}")
    assert not failures, "\n\n".join(failures)
    assert set(ran) | set(SKIPPED) == set(commands)
    # what the commands claim to make, they made
    for made in ("study/study.md", "study/fig3.png", "reports/table4/report.md", "reports/today/report.md",
                 "my-configs/table4.yaml", "reports/mine/report.md", "reports/live/report.md", "S.mcap", "x.mcap"):
        assert (tmp_path / made).is_file(), made


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
