"""The simulated device's fault injection itself: seeded, counted, and doing what it says."""
from __future__ import annotations

import can
import pytest

from rig.drivers.profiles.rig_nodes.master import Master
from rig.drivers.canopen_ids import NMT_START
from rig.drivers.profiles.rig_nodes.protocol import load_layout
from rig.config_io.strict_yaml import ConfigError, load_dataclass
from rig.sim_device.device import SimConfig, SimDevice
from rig.sim_device.faults import FaultConfig
from rig.plant import PendulumParams

LAYOUT = load_layout()
T = 1e-3


class Wire:
    """The rig's frames straight into a device; what it sends, kept in order."""

    def __init__(self, faults: FaultConfig, clock: str = "sim") -> None:
        self.out: list[can.Message] = []
        self.now = 0.0
        self.dev = SimDevice(LAYOUT, PendulumParams(), SimConfig(faults=faults), clock, T,
                             lambda m: self.out.append(can.Message(arbitration_id=m.arbitration_id,
                                                                   is_extended_id=False, data=bytes(m.data))))
        self.master = Master(LAYOUT, self)
        self.master.nmt(NMT_START)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.dev.handle(msg, self.now)

    def sync(self) -> int:
        """One SYNC with the master's next counter (1..overflow), the frame the rig_nodes profile sends."""
        m = self.master
        m.counter = m.counter % m.overflow + 1
        self.send(can.Message(arbitration_id=LAYOUT.sync.cob_id, is_extended_id=False, data=[m.counter]))
        return m.counter

    def ids(self) -> list[int]:
        ids = [m.arbitration_id for m in self.out]
        self.out.clear()
        return ids


def answers(faults: FaultConfig, n: int = 400) -> list[list[int]]:
    wire = Wire(faults)
    wire.ids()
    out = []
    for _ in range(n):
        wire.sync()
        out.append(wire.ids())
    return out


ENC = LAYOUT.encoder_position.cob_id


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    a = answers(FaultConfig(drop_tx_rate=0.1, seed=7))
    assert a == answers(FaultConfig(drop_tx_rate=0.1, seed=7))
    assert a != answers(FaultConfig(drop_tx_rate=0.1, seed=8))
    lost = sum(ENC not in ids for ids in a)
    assert 10 < lost < 80          # about 10 % of 400


def test_drop_tx_limited_to_named_frames() -> None:
    a = answers(FaultConfig(drop_tx_rate=1.0, tx_frames=("amplifier_status",)))
    status = LAYOUT.amplifier_status.cob_id
    assert all(ENC in ids and status not in ids for ids in a)


def test_stall_mutes_everything_but_still_obeys() -> None:
    wire = Wire(FaultConfig(stall_after_s=0.01))
    for _ in range(10):
        wire.sync()
    assert ENC in wire.ids()
    for _ in range(5):
        wire.sync()
    assert wire.ids() == []
    assert wire.dev.faults.muted["encoder_position"] == 5
    wire.master.nmt(0x02)                       # it still hears NMT stop
    assert not wire.dev.amplifier.operational


def test_lockstep_latency_releases_answers_whole_ticks_late_in_order() -> None:
    # 2.5 ms at T = 1 ms: the answer to SYNC k comes out just before the answer to SYNC k+3
    wire = Wire(FaultConfig(encoder_latency_s=0.0025))
    wire.ids()
    counters = []
    for _ in range(8):
        c = wire.sync()
        got = [m for m in wire.out if m.arbitration_id == ENC]
        counters.append((c, [LAYOUT.encoder_position.unpack(m.data)[1] for m in got]))
        wire.out.clear()
    assert counters[:3] == [(1, []), (2, []), (3, [])]
    assert counters[3:] == [(4, [1]), (5, [2]), (6, [3]), (7, [4]), (8, [5])]


def test_real_clock_latency_is_a_timer_not_a_sleep() -> None:
    wire = Wire(FaultConfig(encoder_latency_s=0.0004), clock="real")
    wire.ids()
    wire.now = 0.010
    wire.sync()
    assert ENC not in wire.ids()                 # not yet: the status went out, the answer waits
    assert wire.dev.next_timer(0.010) == pytest.approx(0.0004)
    wire.dev.poll(0.0103)
    assert ENC not in wire.ids()
    wire.dev.poll(0.0104)
    assert ENC in wire.ids()


def test_lost_sync_does_not_shift_lockstep_time() -> None:
    # the device counts SYNC periods from the counter, so a SYNC lost on the way keeps time right
    wire = Wire(FaultConfig(drop_rx_rate=0.2, rx_frames=("sync",), seed=3))
    wire.ids()
    seen = 0
    for i in range(300):                         # > 240: across the counter's wrap-around
        wire.sync()
        if ENC in wire.ids():
            seen += 1
            assert wire.dev.t == pytest.approx(i * T, abs=1e-12)
    assert 300 - seen == wire.dev.faults.dropped_rx["sync"] > 20


@pytest.mark.parametrize("kind", ["dlc", "payload", "id"])
def test_corruption_kinds(kind: str) -> None:
    wire = Wire(FaultConfig(corrupt_rate=1.0, corrupt_kind=kind, tx_frames=("encoder_position",)))
    wire.ids()
    wire.sync()
    enc_len = LAYOUT.encoder_position.dlc
    frames = list(wire.out)
    if kind == "id":
        known = {c.cob_id for c in LAYOUT.codecs.values()}
        assert ENC not in [m.arbitration_id for m in frames]
        assert any(m.arbitration_id not in known for m in frames)
    else:
        (enc,) = [m for m in frames if m.arbitration_id == ENC]
        assert (len(enc.data) != enc_len) if kind == "dlc" else (len(enc.data) == enc_len)


def test_injected_amplifier_fault_latches_with_emcy() -> None:
    wire = Wire(FaultConfig(amp_fault_at_s=0.005, amp_fault_code=0x4210))
    from rig.drivers.profiles.rig_nodes.amplifier import AmplifierDriver
    amp = AmplifierDriver(LAYOUT, wire)
    amp.enable(3.0)
    for _ in range(10):
        wire.sync()
    assert wire.dev.amp_fault == 0x4210 and wire.dev.applied == 0.0
    emcy = [m for m in wire.out if m.arbitration_id == LAYOUT.amplifier_emcy.cob_id]
    assert len(emcy) == 1 and amp.handle_emcy(emcy[0].data, 0.0) == 0x4210
    amp.send(3.0)
    assert wire.dev.applied == 0.0               # latched until a fault reset


@pytest.mark.parametrize("data, field", [
    ({"drop_tx_rate": 1.5}, "faults.drop_tx_rate"),
    ({"corrupt_rate": -0.1}, "faults.corrupt_rate"),
    ({"encoder_latency_s": -1e-3}, "faults.encoder_latency_s"),
    ({"corrupt_kind": "bits"}, "faults.corrupt_kind"),
    ({"tx_frames": ["encoder_posiiton"]}, "faults.tx_frames[0]"),
    ({"amp_fault_code": 0}, "faults.amp_fault_code"),
    ({"stall_after": 1.0}, "faults.stall_after"),
    ({"drop_rx_rate": "often"}, "faults.drop_rx_rate"),
])
def test_bad_fault_config_names_the_field(data: dict, field: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_dataclass(SimConfig, {"faults": data}, "sim.yaml")
    assert err.value.field == field and "\n" not in str(err.value)
