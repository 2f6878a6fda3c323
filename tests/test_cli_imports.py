"""What the quick commands import: `rig --help`, a rejected config and `rig report` must not pay for
scipy (~1 s of imports), and a report imports matplotlib's Figure + Agg only, never pyplot.

Each case runs in a fresh interpreter and prints the heavy modules it ended up with, so the
test is about the import structure, not about time: it holds on a loaded machine.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import config_dir_copy
from tests.test_session import record_session

HEAVY = ("scipy", "matplotlib", "matplotlib.pyplot", "can", "yaml")

PROBE = """
import json, sys
import rig.cli
{body}
print(json.dumps({{"result": result, "loaded": [m for m in {heavy!r} if m in sys.modules]}}))
"""


def probe(body: str) -> tuple[object, set[str], str]:
    """(what ``body`` left in ``result``, the HEAVY modules loaded, stderr) in a fresh interpreter."""
    proc = subprocess.run([sys.executable, "-c", PROBE.format(body=body, heavy=HEAVY)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return out["result"], set(out["loaded"]), proc.stderr


def test_building_the_parser_imports_no_sub_command() -> None:
    result, loaded, _ = probe("p = rig.cli.build_parser(); result = sorted(p._subparsers._group_actions[0].choices)")
    assert result == sorted(__import__("rig.cli").cli.COMMANDS)
    assert loaded == set(), loaded


def test_rig_help_imports_no_sub_command() -> None:
    body = ("import contextlib, io\n"
            "buf = io.StringIO()\n"
            "with contextlib.redirect_stdout(buf):\n"
            "    try:\n"
            "        rig.cli.main(['--help'])\n"
            "    except SystemExit as exc:\n"
            "        result = [exc.code, buf.getvalue()]\n")
    (code, text), loaded, _ = probe(body)
    assert code == 0 and "report" in text and "run" in text
    assert loaded == set(), loaded


def test_a_bad_config_is_rejected_without_scipy_or_matplotlib(tmp_path) -> None:
    config = config_dir_copy(tmp_path)
    rig_yaml = config / "rig.yaml"
    text = rig_yaml.read_text()
    assert "J: 0.0042" in text
    rig_yaml.write_text(text.replace("J: 0.0042", "J: -1", 1))
    result, loaded, err = probe(f"result = rig.cli.main(['run', '--config', {str(config)!r}, '--clock', 'sim'])")
    assert result == 2
    assert err.count("\n") == 1 and "rig.yaml" in err and "plant.J" in err, err
    assert not loaded & {"scipy", "matplotlib"}, loaded


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("imports") / "foh.mcap"
    record_session(path, duration=3.0, scheme="foh")
    return path


def test_report_imports_figure_and_agg_but_not_pyplot_scipy_or_can(session, tmp_path) -> None:
    out = tmp_path / "report"
    result, loaded, err = probe(f"result = rig.cli.main(['report', {str(session)!r}, '-o', {str(out)!r}])")
    assert result == 0, err
    assert (out / "report.md").is_file() and (out / "time_plots.png").stat().st_size > 0
    assert "matplotlib" in loaded                       # it does draw
    assert not loaded & {"scipy", "matplotlib.pyplot", "can", "yaml"}, loaded


def test_rejecting_a_file_that_is_not_a_session_imports_no_matplotlib(tmp_path) -> None:
    junk = tmp_path / "notes.mcap"
    junk.write_text("not a session\n")
    result, loaded, err = probe(f"result = rig.cli.main(['report', {str(junk)!r}, '-o', {str(tmp_path / 'r')!r}])")
    assert result == 2 and err.count("\n") == 1 and "notes.mcap" in err, err
    assert not loaded & {"scipy", "matplotlib"}, loaded


def test_figures_import_leaves_matplotlibs_docstring_builder_in_place() -> None:
    """The report skips matplotlib's set() docstring generation while importing it: only then."""
    body = ("import matplotlib.artist as a\n"
            "before = a.kwdoc\n"
            "from rig.analysis.plot_canvas import matplotlib_classes\n"
            "Figure, Canvas = matplotlib_classes()\n"
            "result = [a.kwdoc is before, 'linewidth' in a.kwdoc(__import__('matplotlib.lines').lines.Line2D)]\n")
    result, _, _ = probe(body)
    assert result == [True, True]


def test_rig_runs_blas_on_one_thread_unless_the_user_says_otherwise() -> None:
    """BLAS worker threads spin beside the loop after each small design (kalman's CPU was twice its
    wall time): importing rig sets one thread before numpy loads; a user's own setting is kept."""
    body = ("import numpy, scipy.linalg\n"
            "from threadpoolctl import threadpool_info\n"
            "result = sorted({i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas'})\n")
    code = PROBE.format(body=body, heavy=HEAVY)
    for env, expected in (({}, [1]), ({"OPENBLAS_NUM_THREADS": "2"}, None)):
        full = {k: v for k, v in __import__("os").environ.items()
                if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                              env={**full, **env})
        assert proc.returncode == 0, proc.stderr
        threads = json.loads(proc.stdout.strip().splitlines()[-1])["result"]
        if expected is not None:
            assert threads == expected
        else:
            assert threads and threads != [1] or __import__("os").cpu_count() == 1, threads
