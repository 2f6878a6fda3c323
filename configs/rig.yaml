# The motor-pendulum rig: Table 1 of the paper (SI units), used by the rig's model
# (feed-forward, gain design) and by the simulated device's physics.
# Device profile behind the loop (rig.drivers.profiles; `--hardware NAME` overrides):
#   rig_nodes  the rig's own CANopen layout of can.yaml (docs/protocol.md), the default
#   cia402     a CiA 402 drive and a CiA 406 encoder, brought up over SDO (cia402.yaml)
# The plant may instead be an identified one (docs/identify.md): `plant: {from: ../id/plant.yaml}`
# (relative to this file), with only Ra, Ki (Kb, g, l) beside it, the values identification cannot fix.
hardware: rig_nodes
plant:
  m: 0.125      # pendulum mass, kg
  l: 0.33       # pendulum length, m
  g: 9.807      # gravitational acceleration, m/s^2
  J: 0.0042     # rotational inertia, kg m^2
  Ra: 3.4       # armature resistance, Ohm
  Kb: 0.0592    # back-emf constant, V s/rad
  Ki: 0.0592    # torque constant, N m/A
  b: 0.0045     # torsional damping, N m s/rad
# How the rig reads the encoder (every profile; the simulator never reads it, its mounting is
# sim.yaml's encoder_mounting). θ = direction × (count − zero) × 2π / counts_per_rev, positive in
# the direction a positive voltage turns the pendulum (eq. 8). If the bring-up direction check
# (control.yaml direction_check, `rig probe --direction`) says "polarity reversed", set -1.
encoder:
  direction: 1          # 1 | -1
