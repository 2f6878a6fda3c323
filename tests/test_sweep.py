"""rig sweep: deterministic results.csv (reruns, engines), resume, refused points, bad files, seeds."""
from __future__ import annotations

import csv
import importlib.util
import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from rig.cli import main
from rig.config.schema import DEFAULT_CONFIG_DIR
from rig.config.files import ConfigFiles
from rig.sweep.engines import LocalEngine, make_batches
from rig.sweep.metrics import METRICS
from rig.sweep.plan import plan, points, repeat_seed
from rig.sweep.spec import SweepFileError, parse_sweep

SHORT = {"loop.settle_time": 1.0}       # 1.5 s runs: one whole reference cycle of steady state
FOUR = {"duration": 1.5, "fixed": SHORT,
        "grid": {"sensing.scheme": ["zoh", "foh"], "sensing.velocity_cutoff_hz": [20, 40]}}
HAVE_RAY = importlib.util.find_spec("ray") is not None


def _write(tmp_path: Path, data: dict, name: str = "sweep.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _sweep(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["sweep", *args, "--quiet"])
    out, err = capsys.readouterr()
    return code, out, err


def test_four_run_sweep_is_byte_identical_across_reruns_and_worker_counts(tmp_path, capsys) -> None:
    f = _write(tmp_path, FOUR)
    code, out, _ = _sweep(capsys, str(f), "--out", str(tmp_path / "a"), "--jobs", "2")
    assert code == 0, out
    assert _sweep(capsys, str(f), "--out", str(tmp_path / "b"), "--jobs", "1")[0] == 0
    a, b = (tmp_path / "a" / "results.csv").read_bytes(), (tmp_path / "b" / "results.csv").read_bytes()
    assert a == b
    rows = _rows(tmp_path / "a" / "results.csv")
    assert list(rows[0]) == ["run_id", "sensing.scheme", "sensing.velocity_cutoff_hz", *METRICS]
    assert [(r["run_id"], r["sensing.scheme"], r["sensing.velocity_cutoff_hz"]) for r in rows] == [
        ("0000", "zoh", "20"), ("0001", "zoh", "40"), ("0002", "foh", "20"), ("0003", "foh", "40")]
    assert all(r["exit_code"] == "0" and r["reason"] == "completed" and r["cycles"] == "1" for r in rows)
    pp = [float(r["pp_true_pct"]) for r in rows]
    assert len(set(pp)) == 4 and all(0 < x < 20 for x in pp)          # every axis moves the figure
    timings = _rows(tmp_path / "a" / "timings.csv")
    assert [t["status"] for t in timings] == ["ran"] * 4 and all(float(t["wall_s"]) > 0 for t in timings)
    summary = (tmp_path / "a" / "summary.md").read_text()
    assert "4 runs: 4 completed" in summary and "plot_sensing.velocity_cutoff_hz.png" in summary
    assert (tmp_path / "a" / "plot_sensing.velocity_cutoff_hz.png").stat().st_size > 5000


@pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed (pip install 'rig[ray]')")
def test_ray_engine_gives_the_same_results_csv(tmp_path, capsys) -> None:
    f = _write(tmp_path, FOUR)
    assert _sweep(capsys, str(f), "--out", str(tmp_path / "local"), "--jobs", "1")[0] == 0
    code, out, err = _sweep(capsys, str(f), "--out", str(tmp_path / "ray"), "--engine", "ray", "--jobs", "2")
    assert code == 0, err
    assert (tmp_path / "ray" / "results.csv").read_bytes() == (tmp_path / "local" / "results.csv").read_bytes()


def test_ray_engine_without_ray_says_how_to_install(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)        # import ray → ImportError
    f = _write(tmp_path, FOUR)
    code, _, err = _sweep(capsys, str(f), "--out", str(tmp_path / "o"), "--engine", "ray")
    assert code == 2 and err.count("\n") == 1 and "pip install 'rig[ray]'" in err
    assert not (tmp_path / "o").exists()


def test_rerun_skips_finished_runs_keyed_on_the_resolved_config(tmp_path, capsys) -> None:
    f = _write(tmp_path, FOUR)
    out = tmp_path / "o"
    assert _sweep(capsys, str(f), "--out", str(out), "--jobs", "1")[0] == 0
    first = (out / "results.csv").read_bytes()
    code, text, _ = _sweep(capsys, str(f), "--out", str(out), "--jobs", "1")
    assert code == 0 and "0 run now, 4 resumed" in text
    assert (out / "results.csv").read_bytes() == first
    assert [t["status"] for t in _rows(out / "timings.csv")] == ["resumed"] * 4
    # one more axis value: only its two runs are new; a changed fixed value changes every key
    f2 = _write(tmp_path, FOUR | {"grid": FOUR["grid"] | {"sensing.velocity_cutoff_hz": [20, 40, 80]}})
    code, text, _ = _sweep(capsys, str(f2), "--out", str(out), "--jobs", "1")
    assert code == 0 and "2 run now, 4 resumed" in text
    rows = _rows(out / "results.csv")
    assert len(rows) == 6 and {r["sensing.velocity_cutoff_hz"] for r in rows} == {"20", "40", "80"}
    f3 = _write(tmp_path, FOUR | {"fixed": SHORT | {"sensing.foh_lead": 0.25}})
    assert "4 run now, 0 resumed" in _sweep(capsys, str(f3), "--out", str(out), "--jobs", "1")[1]


def test_a_torn_resume_log_line_is_ignored(tmp_path, capsys) -> None:
    f = _write(tmp_path, FOUR)
    out = tmp_path / "o"
    assert _sweep(capsys, str(f), "--out", str(out), "--jobs", "1")[0] == 0
    log = out / "runs.jsonl"
    lines = log.read_text().splitlines(keepends=True)
    log.write_text("".join(lines[:3]) + lines[3][: len(lines[3]) // 2])     # killed mid-write
    assert "1 run now, 3 resumed" in _sweep(capsys, str(f), "--out", str(out), "--jobs", "1")[1]


def test_a_point_the_config_checks_refuse_is_a_row_with_its_reason(tmp_path, capsys) -> None:
    # 200 Hz is fine at T = 1 ms but above the Nyquist frequency of a 4 ms loop
    f = _write(tmp_path, {"duration": 1.5, "fixed": SHORT | {"sensing.scheme": "foh+filter"},
                          "grid": {"loop.period": [0.001, 0.004], "sensing.filter_cutoff_hz": [100, 200]}})
    code, out, _ = _sweep(capsys, str(f), "--out", str(tmp_path / "o"), "--jobs", "1")
    assert code == 0 and "1 refused" in out
    rows = _rows(tmp_path / "o" / "results.csv")
    assert [r["exit_code"] for r in rows] == ["0", "0", "0", "2"]
    bad = rows[3]
    assert (bad["loop.period"], bad["sensing.filter_cutoff_hz"]) == ("0.004", "200")
    assert bad["reason"].startswith("refused: ") and "Nyquist frequency 125 Hz" in bad["reason"]
    assert bad["pp_true_pct"] == "" and rows[2]["pp_true_pct"] != ""
    assert "Refused by the config checks" in (tmp_path / "o" / "summary.md").read_text()


@pytest.mark.parametrize("data, expect", [
    ({"grid": {"sensing.filtr_cutoff_hz": [100]}}, r"grid\.sensing\.filtr_cutoff_hz: unknown field"),
    ({"grid": {"nope.x": [1]}}, r"grid\.nope\.x: unknown config section"),
    ({"grid": {"sensing.scheme": []}}, r"grid\.sensing\.scheme: empty list"),
    ({"grid": {}}, r"grid: empty: nothing to sweep"),
    ({"grid": {"sensing.scheme": "zoh"}}, r"grid\.sensing\.scheme: expected a list"),
    ({"grid": {"sensing.scheme": ["zoh", "cubic"]}}, r"grid\.sensing\.scheme\[1\]: 'cubic' is refused in every run"),
    ({"grid": {"sensing.filter_cutoff_hz": [100, "fast"]}}, r"\[1\]: 'fast' is refused in every run.*expected a number"),
    ({"grid": {"sensing.scheme": ["zoh"]}, "fixed": {"sensing.filter_cutoff_hz": -1}}, r"every run is refused"),
    ({"grid": {"sensing.scheme": ["zoh"]}, "duration": -1}, r"duration: must be positive"),
    ({"grid": {"sensing.scheme": ["zoh"]}, "repeats": 2}, r"repeats: unknown key"),
    ({"grid": {"sensing.scheme": ["zoh"]}, "repeat": 0}, r"repeat: expected an integer >= 1"),
    ({"random": {"n": 3, "ranges": {"plant.J": {"low": 0.005, "high": 0.004}}}}, r"low \(0\.005\) must be below"),
    ({"random": {"n": 3, "ranges": {"plant.J": {"low": 0, "high": 0.004, "log": True}}}}, r"log range needs low > 0"),
    ({"random": {"n": 0, "ranges": {"plant.J": {"low": 0.004, "high": 0.005}}}}, r"random\.n: ranges given but n is 0"),
    ({"grid": {"loop.clock": ["real"]}}, r"loop\.clock: a sweep runs lockstep"),
    ({"grid": {"sim.faults.seed": [1, 2]}, "repeat": 2}, r"repeat > 1 derives sim\.faults\.seed"),
])
def test_bad_sweep_file_is_one_line_exit_2_before_any_run(tmp_path, capsys, data: dict, expect: str) -> None:
    import re
    f = _write(tmp_path, data)
    code, out, err = _sweep(capsys, str(f), "--out", str(tmp_path / "o"))
    assert code == 2
    assert err.count("\n") == 1 and re.search(expect, err) and str(f) in err, err
    assert not (tmp_path / "o").exists()


def test_yaml_error_in_sweep_file_names_the_line(tmp_path, capsys) -> None:
    f = tmp_path / "s.yaml"
    f.write_text("grid:\n  sensing.scheme: [zoh\n")
    code, _, err = _sweep(capsys, str(f), "--out", str(tmp_path / "o"))
    assert code == 2 and "invalid YAML" in err and err.count("\n") == 1


def test_repeat_seeds_derive_from_the_sweep_seed_and_run_id(tmp_path, capsys) -> None:
    data = {"duration": 1.5, "fixed": SHORT | {"sim.faults.drop_tx_rate": 0.05},
            "grid": {"sensing.scheme": ["foh"]}, "repeat": 3, "random": {"seed": 7}}
    files = ConfigFiles.read(DEFAULT_CONFIG_DIR)
    runs = plan(parse_sweep(data, "s", files.mappings), files)
    assert [r.run_id for r in runs] == ["0000.0", "0000.1", "0000.2"]
    seeds = [r.task.overrides["sim.faults.seed"] for r in runs]
    assert seeds == [repeat_seed(7, r.run_id) for r in runs] and len(set(seeds)) == 3
    again = plan(parse_sweep(data | {"random": {"seed": 8}}, "s", files.mappings), files)
    assert not {r.task.overrides["sim.faults.seed"] for r in again} & set(seeds)
    f = _write(tmp_path, data)
    assert _sweep(capsys, str(f), "--out", str(tmp_path / "o"), "--jobs", "1")[0] == 0
    rows = _rows(tmp_path / "o" / "results.csv")
    assert [int(r["seed"]) for r in rows] == seeds and [r["repeat"] for r in rows] == ["0", "1", "2"]
    lost = [int(r["lost_frames"]) for r in rows]
    assert all(n > 0 for n in lost) and len(set(lost)) > 1         # the seeds reach the simulator's faults


def test_random_samples_are_deterministic_and_in_range() -> None:
    spec = parse_sweep({"grid": {"sensing.scheme": ["zoh", "foh"]},
                        "random": {"n": 50, "seed": 3, "ranges": {"plant.J": {"low": 0.004, "high": 0.005},
                                                                  "sim.plant.b": {"low": 1e-3, "high": 1e-1,
                                                                                  "log": True}}}}, "s")
    pts = points(spec)
    assert len(pts) == 100 and pts == points(spec)
    assert pts[:50] == [p | {"sensing.scheme": "zoh"} for p in pts[50:]] or \
        [{k: v for k, v in p.items() if k != "sensing.scheme"} for p in pts[:50]] == \
        [{k: v for k, v in p.items() if k != "sensing.scheme"} for p in pts[50:]]
    js, bs = [p["plant.J"] for p in pts], [p["sim.plant.b"] for p in pts]
    assert all(0.004 <= j < 0.005 for j in js) and all(1e-3 <= b < 1e-1 for b in bs)
    # log-uniform: about half the samples below the geometric midpoint 1e-2
    assert 15 <= sum(b < 1e-2 for b in bs[:50]) <= 35


def test_batches_cover_every_task_once_longest_first() -> None:
    files = ConfigFiles.read(DEFAULT_CONFIG_DIR)
    spec = parse_sweep({"grid": {"loop.duration": [1.5, 3.0, 2.0], "sensing.scheme": ["zoh", "foh", "edge"]},
                        "fixed": SHORT, "repeat": 5}, "s", files.mappings)
    tasks = [r.task for r in plan(spec, files)]
    batches = make_batches(tasks, 2)
    flat = [t.run_id for b in batches for t in b]
    assert sorted(flat) == sorted(t.run_id for t in tasks) and len(batches) == 8
    assert [t.weight for b in batches for t in b] == sorted((t.weight for t in tasks), reverse=True)


def test_local_engine_in_process_and_pool_agree() -> None:
    from rig.sweep.engines import Job
    from rig.sweep.execute import run_tasks
    from rig.sweep.metrics import run_metrics
    files = ConfigFiles.read(DEFAULT_CONFIG_DIR)
    spec = parse_sweep(FOUR, "s", files.mappings)
    tasks = [r.task for r in plan(spec, files)]
    one = run_tasks(tasks, Job(files, run_metrics), LocalEngine(1))
    two = run_tasks(tasks, Job(files, run_metrics), LocalEngine(2))
    assert {k: v[0] for k, v in one.items()} == {k: v[0] for k, v in two.items()}
    assert all(not math.isnan(v[0]["pp_true_pct"]) for v in one.values())


def test_log_true_writes_a_session_per_run(tmp_path, capsys) -> None:
    from rig.session.reader import load_session
    f = _write(tmp_path, {"duration": 1.5, "fixed": SHORT, "grid": {"sensing.scheme": ["zoh", "foh"]}, "log": True})
    assert _sweep(capsys, str(f), "--out", str(tmp_path / "o"), "--jobs", "1")[0] == 0
    path = tmp_path / "o" / "sessions" / "0001.mcap"
    s = load_session(path)
    assert s.meta["scheme"] == "foh" and json.loads(s.meta["set"])["sensing.scheme"] == "foh"
    capsys.readouterr()
    assert main(["replay", str(path), "--rerun"]) == 0           # the session reproduces its run
    assert "identical" in capsys.readouterr().out


def test_sweep_errors_name_the_file(tmp_path) -> None:
    with pytest.raises(SweepFileError, match=r"^x\.yaml: fixed\.sensing\.nope: unknown field"):
        parse_sweep({"fixed": {"sensing.nope": 1}, "grid": {"sensing.scheme": ["zoh"]}}, "x.yaml")


def _die_once(cfg, result, task):
    """Evaluator that kills its worker process the first time (a node lost mid-batch)."""
    import os
    from rig.sweep.metrics import run_metrics
    marker = Path(task.tag)
    if not marker.exists():
        marker.write_text("died")
        os._exit(1)
    return run_metrics(cfg, result, task)


@pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed (pip install 'rig[ray]')")
def test_ray_retries_the_batch_of_a_dying_worker(tmp_path) -> None:
    import dataclasses
    import ray
    from rig.sweep.engines import Job, RayEngine
    from rig.sweep.execute import run_tasks
    from rig.sweep.metrics import run_metrics
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])    # workers need not import tests/
    files = ConfigFiles.read(DEFAULT_CONFIG_DIR)
    tasks = [dataclasses.replace(r.task, tag=str(tmp_path / "died")) for r in plan(parse_sweep(FOUR, "s"), files)]
    got = run_tasks(tasks, Job(files, _die_once), RayEngine(jobs=2))
    want = run_tasks(tasks, Job(files, run_metrics), LocalEngine(1))
    assert (tmp_path / "died").exists()                                 # a worker did die ...
    assert {k: v[0] for k, v in got.items()} == {k: v[0] for k, v in want.items()}   # ... and nothing was lost


@pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed (pip install 'rig[ray]')")
def test_ray_address_nobody_answers_is_one_line(tmp_path, capsys) -> None:
    f = _write(tmp_path, FOUR)
    code, _, err = _sweep(capsys, str(f), "--out", str(tmp_path / "o"), "--engine", "ray", "--address", "127.0.0.1:1")
    assert code == 1 and err.count("\n") == 1 and "--address 127.0.0.1:1: nothing answers there" in err


def test_the_docs_sweep_example_is_a_valid_sweep_file() -> None:
    page = (Path(__file__).resolve().parents[1] / "docs" / "sweeps.md").read_text()
    block = page.split("runs many lockstep runs from one file:", 1)[1].split("```yaml\n", 1)[1].split("```", 1)[0]
    files = ConfigFiles.read(DEFAULT_CONFIG_DIR)
    spec = parse_sweep(yaml.safe_load(block), "docs/sweeps.md", files.mappings)
    runs = plan(spec, files)
    assert len(runs) == 2 * 2 * spec.random.n * spec.repeat and all(r.task is not None for r in runs)


def test_summary_plot_of_equal_values_per_scheme(tmp_path) -> None:
    # zoh ignores the filter cutoff: equal figures, whose mean rounds past their min/max
    from rig.sweep.summary import plot_axis
    m = {"exit_code": 0, "pp_encoder_pct": 0.1, "pp_true_pct": 0.1}
    rows = [{"values": {"sensing.scheme": "zoh", "sensing.filter_cutoff_hz": fc}, "scheme": "zoh", "metrics": m}
            for fc in (100, 200, 300)]
    assert sum([0.1] * 3) / 3 > 0.1
    plot_axis(tmp_path / "p.png", "sensing.scheme", rows, False, False)
    assert (tmp_path / "p.png").stat().st_size > 5000


def test_summary_plot_axis_has_its_unit_and_the_legend_is_off_the_bands(tmp_path) -> None:
    from rig.sweep.summary import axis_label, plot_axis
    assert axis_label("sim.plant.J") == "sim.plant.J (kg m^2)" and axis_label("plant.Ra") == "plant.Ra (Ohm)"
    assert axis_label("sensing.filter_cutoff_hz") == "sensing.filter_cutoff_hz (Hz)"
    assert axis_label("sensing.scheme") == "sensing.scheme"          # no unit to give
    rows = [{"values": {"sim.plant.J": j}, "scheme": s, "run_id": f"{s}{i}",
             "metrics": {"exit_code": 0, "pp_encoder_pct": 1.0 + j * k, "pp_true_pct": 0.5 + j * k}}
            for i, j in enumerate((0.004, 0.0042, 0.0045)) for k, s in enumerate(("zoh", "foh")) for _ in (0, 1)]
    fig = plot_axis(tmp_path / "p.png", "sim.plant.J", rows, False, False)
    assert all(ax.get_xlabel() == "sim.plant.J (kg m^2)" for ax in fig.axes)
    renderer = fig.canvas.get_renderer()
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    assert [t.get_text() for t in legend.get_texts()] == ["zoh", "foh"]
    for ax in fig.axes:                                  # beside the plots, not on a line or band
        assert not box.overlaps(ax.get_window_extent(renderer))
    assert box.x1 <= fig.bbox.x1                          # and inside the PNG


def test_a_point_the_model_calls_unstable_is_a_refused_row(tmp_path, capsys) -> None:
    # a 25 Hz low-pass inside the loop costs all the phase margin; zoh does not use the filter
    f = _write(tmp_path, {"duration": 1.5, "fixed": SHORT,
                          "grid": {"sensing.scheme": ["zoh", "zoh+filter"], "sensing.filter_cutoff_hz": [25, 200]}})
    code, out, _ = _sweep(capsys, str(f), "--out", str(tmp_path / "o"), "--jobs", "1")
    assert code == 0 and "1 refused" in out
    rows = _rows(tmp_path / "o" / "results.csv")
    assert [r["exit_code"] for r in rows] == ["0", "0", "2", "0"]
    assert "unstable" in rows[2]["reason"] and rows[2]["sensing.filter_cutoff_hz"] == "25"


def test_a_job_carries_the_profile_files_to_a_node_without_the_directory(tmp_path) -> None:
    """A Ray node of another machine has no copy of --config DIR: the cia402 profile's own files
    (cia402.yaml, the EDS files) travel in ConfigFiles and are put in a temporary directory there."""
    import pickle
    import shutil
    from rig.sweep.metrics import run_metrics
    from rig.sweep.worker import run_batch
    d = tmp_path / "cfg"
    shutil.copytree(DEFAULT_CONFIG_DIR, d, ignore=shutil.ignore_patterns("__pycache__", "*.py"))
    rig_yaml = d / "rig.yaml"
    rig_yaml.write_text(rig_yaml.read_text().replace("hardware: rig_nodes", "hardware: cia402"))
    files = ConfigFiles.read(d)
    assert "cia402.yaml" in files.extra and any(k.endswith(".eds") for k in files.extra)
    spec = parse_sweep({"duration": 1.5, "fixed": SHORT, "grid": {"sensing.scheme": ["foh"]}}, "s", files.mappings)
    task = plan(spec, files)[0].task                           # planned where the directory is
    shipped = pickle.loads(pickle.dumps(files))
    shutil.rmtree(d)                                           # the node does not have the directory
    assert not shipped.present()
    with shipped.localized() as here:
        assert here.directory != d and (here.directory / "cia402.yaml").is_file() and here.present()
        (run_id, row, _), = run_batch(here, [task], run_metrics)
        where = here.directory
    assert not where.exists()                                  # the temporary copy is gone afterwards
    assert row["exit_code"] == 0 and row["reason"] == "completed" and row["pp_true_pct"] is not None


def test_a_config_directory_present_here_is_used_in_place(tmp_path) -> None:
    files = ConfigFiles.read(DEFAULT_CONFIG_DIR)
    with files.localized() as here:
        assert here is files


@pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed (pip install 'rig[ray]')")
def test_the_local_ray_listens_on_loopback_only_and_turns_away_a_wrong_token(tmp_path) -> None:
    import os
    import subprocess
    import ray
    from rig.sweep.engines import RayEngine
    before = {k: os.environ.get(k) for k in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")}
    engine = RayEngine(jobs=1)
    assert engine._init()
    try:
        gcs = ray.get_runtime_context().gcs_address
        assert gcs.startswith("127.0.0.1:")
        listening = _listening_addresses(_descendants(os.getpid()))
        assert listening, "no Ray listening sockets found"
        assert all(ip.is_loopback for ip, _ in listening), listening
        env = dict(os.environ, RAY_AUTH_TOKEN="0" * 64)
        probe = subprocess.run([sys.executable, "-c", f"import ray; ray.init(address={gcs!r}, log_to_driver=False)"],
                               env=env, capture_output=True, text=True, timeout=300)
        assert probe.returncode != 0 and "uthentication" in probe.stderr
    finally:
        ray.shutdown()
        engine._shutdown_local()
    assert {k: os.environ.get(k) for k in before} == before     # this process's environment is put back


def _descendants(pid: int) -> set[int]:
    """pid and every process below it (from /proc: Ray's own processes)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        out.add(p)
        todo += children.get(p, [])
    return out


def _listening_addresses(pids: set[int]) -> list[tuple[Any, int]]:
    """(ip, port) of every listening TCP socket the processes hold, from /proc/net/tcp{,6}."""
    import ipaddress
    import os
    inodes = set()
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    out = []
    for table, width in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 16)):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:            # 0A: LISTEN
                continue
            hex_ip, hex_port = f[1].split(":")
            raw = bytes.fromhex(hex_ip)
            # the kernel prints the address as 32-bit words in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            ip = ipaddress.ip_address(raw)
            ip = getattr(ip, "ipv4_mapped", None) or ip           # ::ffff:127.0.0.1 is 127.0.0.1
            out.append((ip, int(hex_port, 16)))
    return out
