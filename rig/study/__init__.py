"""``rig study``: the paper's analysis (Fig. 3, Tables 2-3, Fig. 8) regenerated from the model.

* ``paper``        - the paper's published numbers, for side-by-side display only;
* ``fig3``         - ZOH/FOH hold frequency response (measured with rig.sensing's objects);
* ``sensing_only`` - Table 2: the reference through the encoder and each sensing scheme;
* ``closed_loop``  - Table 3 and the sweeps: lockstep runs of the full rig over CAN;
* ``figures``      - the PNGs.

Nothing here is tuned to the paper: every number comes from configs/ and the model.
"""
