# `rig experiment table4` (this packaged file; `rig init DIR` copies it): the paper's Table 4 experiment, one session per scheme,
# each logged to MCAP, then report.md (table beside the paper's values, Fig. 8 DFT, time plots).
schemes: [zoh, foh, zoh+filter, foh+filter]   # run one after another, in this order
duration: 10.0          # s of control per session (steady state: the last whole cycles after settle_time)
clock: auto             # auto: sim (lockstep, deterministic) on the embedded device, real on a bus | real | sim
config: null            # rig config directory, relative to this file (null: the packaged defaults)
output: reports/table4  # relative to the current directory: sessions/NN_scheme.mcap and report.md
iface: null             # null: the embedded simulated device; or vcan0, can0, ... (--iface overrides)
pause: 0.0              # s between sessions (give a real pendulum time to come to rest)
