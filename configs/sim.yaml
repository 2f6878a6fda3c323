# The simulated device (sim_device/): options a real rig does not have.
nonlinear: false        # true: gravity term -(mgl/2J) sin(theta) instead of the linearised eq. 8
quantiser: floor        # encoder counts = floor(theta / 0.09 deg): an incremental encoder counts edges
voltage_limit: 12.0     # amplifier output rail, V (about 4.5x the 2.7 V feed-forward peak of eq. 7)
initial_angle: 0.0      # rad, hanging at rest
initial_velocity: 0.0   # rad/s
truth_output: true      # also send the unquantised angle (sim_truth frame) for true-error figures
# How the simulated encoder sits on the shaft (both profiles): normal: its count grows with θ (the
# direction a positive voltage turns the pendulum; cia402: with 0x6000's code-sequence bit clear,
# its reset value) | reversed: the negated count of the normal mounting | detached: not on this
# shaft (the count never moves). The rig's encoder.direction (rig.yaml) is not read here.
encoder_mounting: normal
master_timeout_ms: null # null: amplifier_master_timeout_ms of can.yaml
master_heartbeat_clock: sim  # cia402 drive's consumer 0x1016: sim (device clock) | wall (wall time, as real devices)
sync_delay_s: 0.0       # cia402 device: wall s spent on each SYNC (a slow host: lockstep slower than real time)
# Simulated physics differing from rig.yaml's plant (which the rig's model, feed-forward, gains and
# the kalman observer use), for model-mismatch studies: a number replaces rig.yaml's value in the
# simulator only; null keeps it (e.g. J: 0.005, or `--set sim.plant.J=0.005`). coulomb: Coulomb
# friction torque, N m (0: none; the model has no friction term), integrated exactly (docs/identify.md).
plant: {m: null, l: null, g: null, J: null, Ra: null, Kb: null, Ki: null, b: null, coulomb: 0.0}
faults:                 # fault injection (sim_device/faults.py, docs/faults.md); all off by default
  seed: 0               # one seeded RNG: same seed, same faults (lockstep runs repeat exactly)
  drop_rx_rate: 0.0     # fraction of the rig's frames (rx_frames) the device never sees
  drop_tx_rate: 0.0     # fraction of the device's frames (tx_frames) lost on the way out
  rx_frames: []         # frames drop_rx_rate applies to; []: sync, amplifier_command, nmt, master_heartbeat
  tx_frames: []         # frames drop_tx_rate/corrupt_rate apply to; []: all the device sends but sim_truth
  encoder_latency_s: 0.0  # added delay of every encoder answer, s (lockstep: late by ceil(delay/T) ticks)
  encoder_jitter_s: 0.0   # plus a uniform random 0..jitter, s
  stall_after_s: null   # device time after which the device transmits nothing more (null: never)
  corrupt_rate: 0.0     # fraction of the device's frames (tx_frames) corrupted
  corrupt_kind: dlc     # dlc: wrong length | payload: random bytes | id: unknown CAN id | mixed
  amp_fault_at_s: null  # device time of an amplifier fault: output 0 V, EMCY amp_fault_code (null: never)
  amp_fault_code: 0x2310  # CiA 301 error code (0x2310 over-current)
