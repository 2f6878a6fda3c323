"""Issue 25's model comparison on one plant, short (docs/identify.md has the three-plant table from
benchmarks/model_comparison.py): the simulator is a drawn plant (Table 1 ± 30 %, Coulomb friction),
`rig identify` runs on it in lockstep with the quantisation on, and `rig run --sensing foh` tracks
with the rig's model Table 1, the identified plant and the true plant in turn. The identified
model's peak-to-peak error (each model's mean over runs with J moved by up to 2e-4, as the
benchmark figures it) is within 5 % of the true model's; the Table 1 model's is not, so the
comparison does resolve a model error of that size."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "model_comparison.py"


@pytest.fixture(scope="module")
def comparison():
    spec = importlib.util.spec_from_file_location("model_comparison", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_identified_model_tracks_within_5_percent_of_the_true_model(comparison, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)              # rig identify's session goes to ./sessions
    r = comparison.compare(seed=4, duration=4.0, id_duration=10.0, boot=2, work=tmp_path)
    assert r["c"] > 0.0                      # a plant with friction
    runs, mean = r["runs"], comparison.mean
    assert all(len(v) == len(comparison.JITTER) for v in runs.values())
    for reading in ("encoder", "true"):
        ref = mean(runs["true"], reading)
        assert abs(mean(runs["identified"], reading) - ref) <= 0.05 * ref, (reading, runs)
        assert mean(runs["table1"], reading) > 1.05 * ref, (reading, runs)
