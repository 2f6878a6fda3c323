# CAN layout of the rig: the single source of truth for ids, byte layouts and scaling.
# Read by drivers/ (the rig side) and sim_device/ (the simulated devices) alike;
# docs/protocol.md is generated from this file by `python tools/gen_protocol_doc.py`.
# CANopen conventions: NMT 0x000, SYNC 0x080, EMCY 0x080+node, TPDO1 0x180+node,
# RPDO1 0x200+node, heartbeat 0x700+node. All multi-byte fields are little-endian.
byte_order: little
bitrate: 1000000
nodes:
  master: 0x01        # the rig (SYNC producer, NMT master); its heartbeat guards the amplifier
  encoder: 0x10
  amplifier: 0x20
heartbeat_period_ms: 100          # producer heartbeat of every node
amplifier_master_timeout_ms: 20   # amplifier drops to 0 V if no SYNC/master heartbeat for this long
encoder_counts_per_rev: 4000
sync_counter_overflow: 240        # CANopen SYNC counter runs 1..240
frames:
  nmt:
    cob_id: 0x000
    sender: master
    when: "before a run: reset communication (0x82), then start once both nodes sent boot-up; stop after it"
    fields:
      - {name: command, type: u8, doc: "0x01 start, 0x02 stop, 0x80 pre-operational, 0x81 reset node, 0x82 reset communication"}
      - {name: node, type: u8, doc: "target node id, 0 = all nodes"}
  sync:
    cob_id: 0x080
    sender: master
    when: every control tick (1 kHz)
    fields:
      - {name: counter, type: u8, doc: "SYNC counter 1..sync_counter_overflow; the encoder echoes it"}
  encoder_position:
    cob_id: 0x190
    sender: encoder
    when: on every SYNC (synchronous TPDO1), sampled at SYNC reception
    fields:
      - {name: position, type: i32, unit: count, doc: "angle from the hanging equilibrium, 4000 counts/rev, as the encoder counts (θ = encoder.direction × count)"}
      - {name: sync_counter, type: u8, doc: "counter of the SYNC this sample answers"}
      - {name: status, type: u8, doc: "bit0 ready, bit1 fault, bit2 position not valid"}
  amplifier_command:
    cob_id: 0x220
    sender: master
    when: every control tick, after the encoder sample was processed (RPDO1)
    fields:
      - {name: controlword, type: u16, doc: "0x000F enable operation, 0x0006 shutdown (output off), 0x0080 fault reset"}
      - {name: voltage, type: i16, scale: 0.001, unit: V, doc: "armature voltage command, 1 mV/bit, clamped to the amplifier's limit"}
  amplifier_status:
    cob_id: 0x1A0
    sender: amplifier
    when: on every SYNC (synchronous TPDO1)
    fields:
      - {name: statusword, type: u16, doc: "bit0 ready, bit1 operation enabled, bit3 fault, bit7 warning, bit11 voltage limit active"}
      - {name: current, type: i16, scale: 0.001, unit: A, doc: "measured armature current, 1 mA/bit"}
      - {name: voltage, type: i16, scale: 0.001, unit: V, doc: "armature voltage actually applied, 1 mV/bit"}
  encoder_emcy:
    cob_id: 0x090
    sender: encoder
    when: on a fault, and with code 0x0000 when it clears
    fields:
      - {name: error_code, type: u16, doc: "CiA 301 emergency error code"}
      - {name: error_register, type: u8}
      - {name: vendor, type: bytes5, doc: "manufacturer-specific, zero"}
  amplifier_emcy:
    cob_id: 0x0A0
    sender: amplifier
    when: on a fault, and with code 0x0000 when it clears
    fields:
      - {name: error_code, type: u16, doc: "0x2310 over-current, 0x3210 over-voltage, 0x8130 master lost (heartbeat/SYNC timeout), 0x5000 hardware"}
      - {name: error_register, type: u8}
      - {name: vendor, type: bytes5, doc: "manufacturer-specific, zero"}
  master_heartbeat:
    cob_id: 0x701
    sender: master
    when: every heartbeat_period_ms
    fields:
      - {name: state, type: u8, doc: "0x00 boot-up, 0x04 stopped, 0x05 operational, 0x7F pre-operational"}
  encoder_heartbeat:
    cob_id: 0x710
    sender: encoder
    when: every heartbeat_period_ms; boot-up (state 0x00) on power-up and after an NMT reset
    fields:
      - {name: state, type: u8, doc: "NMT state, as master_heartbeat"}
  amplifier_heartbeat:
    cob_id: 0x720
    sender: amplifier
    when: every heartbeat_period_ms; boot-up (state 0x00) on power-up and after an NMT reset
    fields:
      - {name: state, type: u8, doc: "NMT state, as master_heartbeat"}
  sim_truth:
    cob_id: 0x5F0
    sender: sim-device only (a real rig never sends it)
    when: on every SYNC, right after encoder_position, when the simulator's truth output is on
    fields:
      - {name: angle, type: f32, unit: rad, doc: "true, unquantised pendulum angle at the SYNC"}
      - {name: velocity, type: f32, unit: rad/s, doc: "true angular velocity at the SYNC"}
