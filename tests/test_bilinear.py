"""rig.sensing.bilinear is scipy.signal.bilinear's arithmetic without its import: the designed
coefficients are the very floats the recorded sessions ran with (exact hex values below, from
scipy 1.17.1's design), and agree with whatever scipy is installed."""
from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
from hypothesis import assume, given, settings, strategies as st

from rig.sensing.bilinear import BadCoefficients, bilinear

# (cutoff Hz, b, a) at T = 1 ms: the low-pass at 100 and 200 Hz (zeta 0.7071), the 40 Hz dirty derivative
RECORDED = [
    (100.0, ["0x1.144c2e309abdep-4", "0x1.144c2e309abdep-3", "0x1.144c2e309abdep-4"],
     ["0x1.0000000000000p+0", "-0x1.249a94c48529fp+0", "0x1.a6b68142af65bp-2"]),
    (200.0, ["0x1.a70faeac0f903p-3", "0x1.a70faeac0f903p-2", "0x1.a70faeac0f903p-3"],
     ["0x1.0000000000000p+0", "-0x1.7a65c222f87c1p-2", "0x1.910a3ef62f38cp-3"]),
    (40.0, ["0x1.c0a41720b1483p+7", "-0x1.c0a41720b1483p+7"], ["0x1.0000000000000p+0", "-0x1.8d25dd68454dcp-1"]),
]


def designs(fs: float, fc: float, zeta: float) -> list[tuple[list[float], list[float]]]:
    """The analogue prototypes rig's blocks design: the 2nd-order low-pass and the dirty derivative."""
    wa = 2.0 * fs * math.tan(math.pi * fc / fs)
    return [([wa * wa], [1.0, 2.0 * zeta * wa, wa * wa]), ([wa, 0.0], [1.0, wa])]


def test_the_recorded_designs_come_out_bit_for_bit() -> None:
    for fc, b_hex, a_hex in RECORDED:
        proto = designs(1000.0, fc, 0.7071)[0 if len(b_hex) == 3 else 1]
        b, a = bilinear(*proto, 1000.0)
        assert [float(x).hex() for x in b] == b_hex and [float(x).hex() for x in a] == a_hex, fc


@settings(max_examples=300, deadline=None, derandomize=True)
@given(period=st.floats(1e-5, 0.1), frac=st.floats(1e-4, 0.499), zeta=st.floats(0.01, 5.0),
       poly=st.tuples(st.lists(st.floats(-5, 5), min_size=1, max_size=4),
                      st.floats(0.1, 5), st.lists(st.floats(-5, 5), max_size=3)))
def test_agrees_with_the_installed_scipy(period, frac, zeta, poly) -> None:
    """Exactly, for the scipy whose arithmetic it copies; any other scipy to rounding only."""
    import scipy
    from scipy import signal
    exact = scipy.__version__.startswith("1.17.")
    fs = 1.0 / period
    b_any, a0, a_rest = poly
    assume(any(b_any))                   # (scipy itself fails on an all-zero numerator)
    for b, a in designs(fs, frac * fs, zeta) + [(b_any, [a0] + a_rest)]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ours, theirs = bilinear(b, a, fs), signal.bilinear(b, a, fs=fs)
        for x, y in zip(ours, theirs):
            assert x.shape == y.shape
            if exact:
                assert np.array_equal(x, y), (b, a, fs, ours, theirs)
            else:
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-300)


def test_bad_input_is_refused_and_ill_conditioning_warned() -> None:
    for b, a, fs in (([1.0], [0.0, 0.0], 1000.0), ([0.0], [1.0, 1.0], 1000.0), ([1.0], [1.0, 1.0], 0.0), ([1.0], [1.0, 1.0], math.nan)):
        try:
            bilinear(b, a, fs)
        except ValueError as exc:
            assert "bilinear" in str(exc)
        else:
            raise AssertionError((b, a, fs))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        b, _ = bilinear([-1.0, 2.0], [1.0, 1.0], 1.0)     # (2fs - s): no z term left
    assert any(issubclass(w.category, BadCoefficients) for w in caught) and b.size == 1


def test_a_filtered_lockstep_run_does_not_import_scipy_signal() -> None:
    """The point of the copy: scipy.signal's ~0.8 s import is off the run path (fresh interpreter)."""
    code = ("import sys\nfrom rig import runner\nfrom rig.config.load import load_config\n"
            "for s in ('zoh+filter', 'foh+filter', 'foh'):\n"
            "    r = runner.run(load_config().replace(loop={'clock': 'sim', 'duration': 2.2}, sensing={'scheme': s}))\n"
            "    assert r.counters.ticks == 2200, r.reason\n"
            "print(sorted(m for m in sys.modules if m.startswith('scipy.signal')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
