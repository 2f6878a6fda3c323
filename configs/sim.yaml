# The simulated device (sim_device/): options a real rig does not have.
nonlinear: false        # true: gravity term -(mgl/2J) sin(theta) instead of the linearised eq. 8
quantiser: floor        # encoder counts = floor(theta / 0.09 deg): an incremental encoder counts edges
voltage_limit: 12.0     # amplifier output rail, V (about 4.5x the 2.7 V feed-forward peak of eq. 7)
initial_angle: 0.0      # rad, hanging at rest
initial_velocity: 0.0   # rad/s
truth_output: true      # also send the unquantised angle (sim_truth frame) for true-error figures
master_timeout_ms: null # null: amplifier_master_timeout_ms of can.yaml
