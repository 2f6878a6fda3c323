"""The paper's published figures (../shared/paper.md), quoted for side-by-side display only.

Nothing in the rig reads these to compute anything.
"""
from __future__ import annotations

# Fig. 3 inset at 2 Hz, T = 1 ms: (magnitude, phase rad) as printed in section 3
FIG3_2HZ: dict[str, tuple[float, float]] = {"zoh": (0.999993, -6e-3), "foh": (1.000065, -6e-7)}

# peak-to-peak error, % of the reference's peak-to-peak
TABLE2: dict[str, float] = {"zoh": 1.9757, "foh": 1.6986, "zoh+filter": 1.0135, "foh+filter": 0.8662}
TABLE3: dict[str, float] = {"zoh": 2.0286, "foh": 1.5693, "zoh+filter": 1.0755, "foh+filter": 0.9303}
TABLE4: dict[str, float] = {"zoh": 3.3404, "foh": 2.7345, "zoh+filter": 2.2293, "foh+filter": 2.1790}

# Fig. 8: the 2 Hz component of the closed-loop error with FOH, relative to ZOH
FIG8_SUPPRESSION_2HZ = 0.40   # "suppressed by about 40 %"
