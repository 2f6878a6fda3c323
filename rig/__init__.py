"""rig: a hardware-in-the-loop rig driver over CAN (see README.md).

BLAS on one thread in any process that imports rig before numpy: rig's linear algebra is on 2x2
to 4x4 matrices, where BLAS worker threads gain nothing; after each call they spin for ~0.1 s of
a core beside the 1 kHz loop (or beside another sweep worker's run: kalman's lockstep CPU was
1.5-2x its wall time). A value the user has set is kept; numpy imported earlier is not changed.
"""
import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
del _os, _var
