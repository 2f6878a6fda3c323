# The cia402 profile (--hardware cia402): a CiA 402 drive and a CiA 406 encoder on one bus,
# brought up over SDO from their EDS/DCF files (paths relative to this file). The shipped EDS
# files describe the simulated devices (sim-device --hardware cia402); for a real rig, put
# your vendors' files here. docs/protocol.md (cia402 section) says what the rig writes.
bitrate: 1000000
master_node: 0x01           # the rig: NMT master, SYNC producer (its 0x1006 period is loop.period)
master_heartbeat_ms: 10     # the rig's heartbeat (0x701); the drive's consumer guards it
sync_cob_id: 0x080
sync_counter_overflow: 240  # the rig's SYNC carries a counter 1..240
sdo_timeout_s: 1.0          # per SDO answer (canopen's 0.3 s default is too short in an emulated VM)
sdo_retries: 3              # tries per SDO request (canopen's default is 1: no retry)
sim_truth_cob_id: 0x5F0     # the simulator's true angle after each position (real devices never send it)
drive:
  node: 0x20
  eds: eds/drive.eds
  heartbeat_ms: 100         # 0x1017 producer
  consumer_timeout_ms: 25   # 0x1016 sub 1 = (master_node << 16) | T; T > 1.5 x master_heartbeat_ms
  abort_option: 2           # 0x6007 on a lost master: 1 fault, 2 disable voltage, 3 quick stop
  operation: voltage        # voltage: manufacturer voltage mode below | torque: cyclic synchronous torque (10)
  rpdo_transmission: 255    # 255: applied on reception (the paper's timing) | 1: at the next SYNC (+1 period)
  fault_reset: true         # a drive found in fault at bring-up gets a fault reset (rising edge of bit 7)
  voltage:
    mode: -1                # 0x6060 value of the vendor's voltage mode (negative: manufacturer-specific)
    command: {index: 0x2010, subindex: 0, type: i16, scale: 0.001}   # V per raw unit (1 mV)
    actual: {index: 0x2011, subindex: 0, type: i16, scale: 0.001}    # the voltage the drive applies
  torque:
    mode: 10
    interpolation_period_ms: 0   # 0x60C2 (value, index -3 = ms); 0: loop.period
  identity: {vendor: null, product: null}   # 0x1018 sub 1/2 the drive must have (null: not checked)
  # safety_opt_out: {reason: "..."}   # run a drive whose EDS lacks 0x1016/0x6007 (a reason is required)
encoder:
  node: 0x10
  eds: eds/encoder.eds
  heartbeat_ms: 100
  counts_per_rev: 4000      # checked against 0x6001
  zero: rest                # theta = 0: rest (the count with the pendulum still at bring-up) | preset (0x6003)
  identity: {vendor: null, product: null}   # 0x1018 sub 1/2 the encoder must have (null: not checked)
simulated:                  # the simulated drive only (tests of the rig's checks)
  behaviour: normal         # normal | refuse_enable | silent
