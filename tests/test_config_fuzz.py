"""Property tests: a randomly mutated config is either refused with one line naming the file, or
loads with exactly the values the files say (the rest named as defaults). Fixed seeds
(``derandomize``), so every run tries the same examples; ``tools/fuzz.py configs`` runs any seed
for as long as one likes. The mutation classes and the judge: tests/config_mutations.py.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.cli import main
from rig.config.load import load_config
from tests.config_mutations import CLASSES, base_texts, judge, mutate, write_mutant

TEXTS = base_texts()
COMMON = dict(derandomize=True, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@settings(max_examples=320, **COMMON)
@given(cls=st.sampled_from(CLASSES), seed=st.integers(0, 2 ** 32 - 1))
def test_mutated_config_is_refused_in_one_line_or_loads_as_written(cls: str, seed: int) -> None:
    with tempfile.TemporaryDirectory() as td:
        d = write_mutant(Path(td), TEXTS, mutate(TEXTS, cls, seed))
        outcome = judge(d)
    assert outcome.kind in ("handled", "ok"), f"{cls} seed {seed}: {outcome.kind}: {outcome.detail}"


@settings(max_examples=40, **COMMON)
@given(cls=st.sampled_from(CLASSES), seed=st.integers(0, 2 ** 32 - 1))
def test_mutated_config_through_the_command_line(capsys, cls: str, seed: int) -> None:
    """`rig run` itself: exit 2 with one stderr line naming a config file and nothing started, or a
    run (0 completed, 1 a safe stop) whose values are the files' and whose defaults are listed."""
    with tempfile.TemporaryDirectory() as td:
        d = write_mutant(Path(td), TEXTS, mutate(TEXTS, cls, seed))
        expected = judge(d)
        capsys.readouterr()
        code = main(["run", "--config", str(d), "--clock", "sim", "--duration", "0.3", "--quiet", "--no-log"])
        out, err = capsys.readouterr()
        defaults = load_config(d).defaults if expected.kind == "ok" else ()
    if expected.kind == "handled":
        assert code == 2 and out == "" and err.count("\n") == 1 and err.startswith("rig: config error: " + td), err
        assert expected.detail in err
    else:
        assert expected.kind == "ok", expected
        assert code in (0, 1), (code, err)
        assert "shutdown: amplifier disabled" in out, out
        lines = [line for line in out.splitlines() if line.startswith("config defaults used")]
        assert len(lines) == (1 if defaults else 0), out
        assert all(name in lines[0] for name in defaults), (lines, defaults)


@pytest.mark.parametrize("cls", CLASSES)
def test_every_mutation_class_produces_a_change(cls: str) -> None:
    """The fuzzer must really mutate: each class changes some file for most seeds."""
    changed = sum(any(data != TEXTS[name].encode() for name, data in mutate(TEXTS, cls, seed).items())
                  for seed in range(10))
    assert changed >= 8, cls
