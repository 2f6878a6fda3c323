"""SocketCAN error frames decoded (linux/can/error.h), and what the loop does with them."""
from __future__ import annotations

import can
import pytest

from rig.drivers import can_errors as ce
from rig import runner
from rig.control.loop import EXIT_FAULT, EXIT_OK
from rig.analysis.summary import format_summary
from tests.helpers import lockstep_config


def err(cls: int, data: bytes = bytes(8)) -> can.Message:
    """An error frame as python-can's socketcan interface delivers it."""
    return can.Message(arbitration_id=cls, is_extended_id=False, is_error_frame=True, data=data, check=False)


def data(**bytes_at: int) -> bytes:
    d = bytearray(8)
    for key, value in bytes_at.items():
        d[int(key[1:])] = value
    return bytes(d)


def test_bus_off_is_fatal() -> None:
    ev = ce.decode_message(err(ce.ERR_BUSOFF))
    assert ev.kinds == ("bus-off",) and ev.severity == "fatal" and ev.text == "bus-off"


@pytest.mark.parametrize("bit, kind, text", [
    (ce.CRTL_RX_OVERFLOW, "rx-overflow", "controller: RX buffer overflow"),
    (ce.CRTL_TX_OVERFLOW, "tx-overflow", "controller: TX buffer overflow"),
    (ce.CRTL_RX_WARNING, "error-warning", "controller: RX errors reached warning level"),
    (ce.CRTL_TX_WARNING, "error-warning", "controller: TX errors reached warning level"),
    (ce.CRTL_RX_PASSIVE, "error-passive", "controller: RX error-passive"),
    (ce.CRTL_TX_PASSIVE, "error-passive", "controller: TX error-passive"),
])
def test_controller_states(bit: int, kind: str, text: str) -> None:
    ev = ce.decode_message(err(ce.ERR_CRTL, data(d1=bit)))
    assert ev.kinds == (kind,) and ev.text == text and ev.severity == "warning"


def test_back_to_error_active_is_info() -> None:
    ev = ce.decode_message(err(ce.ERR_CRTL, data(d1=ce.CRTL_ACTIVE)))
    assert ev.kinds == ("error-active",) and ev.severity == "info"


def test_restarted_after_bus_off() -> None:
    ev = ce.decode_message(err(ce.ERR_RESTARTED))
    assert ev.kinds == ("restarted",) and ev.text == "controller restarted" and ev.severity == "info"


def test_combined_classes_with_error_counters() -> None:
    # what a controller driver sends on the way to bus-off: TX passive + counters
    ev = ce.decode_message(err(ce.ERR_CRTL | ce.ERR_CNT, data(d1=ce.CRTL_TX_PASSIVE, d6=136, d7=3)))
    assert ev.kinds == ("error-passive", "counters")
    assert ev.text == "controller: TX error-passive; error counters TX 136 RX 3"
    assert (ev.tx_errors, ev.rx_errors) == (136, 3) and ev.severity == "warning"
    ev = ce.decode_message(err(ce.ERR_BUSOFF | ce.ERR_CRTL, data(d1=ce.CRTL_TX_PASSIVE)))
    assert ev.severity == "fatal" and ev.kinds == ("bus-off", "error-passive")


def test_protocol_violation_type_and_location() -> None:
    ev = ce.decode_message(err(ce.ERR_PROT | ce.ERR_BUSERROR, data(d2=0x04 | 0x80, d3=0x19)))
    assert ev.kinds == ("protocol", "bus-error")
    assert ev.text == "protocol violation: bit stuffing error, on transmission at ACK slot; bus error"


def test_ack_transceiver_arbitration_timeout() -> None:
    assert ce.decode_message(err(ce.ERR_ACK)).kinds == ("no-ack",)
    trx = ce.decode_message(err(ce.ERR_TRX, data(d4=0x04)))
    assert trx.text == "transceiver: CANH no wire" and trx.severity == "warning"
    assert ce.decode_message(err(ce.ERR_LOSTARB, data(d0=12))).text == "lost arbitration at bit 12"
    assert ce.decode_message(err(ce.ERR_TX_TIMEOUT)).kinds == ("tx-timeout",)


def test_unspecified_and_unknown_bits_still_readable() -> None:
    assert ce.decode_message(err(ce.ERR_CRTL)).text == "controller problem (unspecified)"
    ev = ce.decode_message(err(0x400))
    assert ev.kinds == ("unknown",) and "0x00000400" in ev.text
    short = ce.decode_error_frame(ce.ERR_CRTL, b"\x00\x10")      # short payload: zero-padded
    assert short.kinds == ("error-passive",)


class InjectingBus:
    """Wraps the rig's bus: hands the loop ``frames`` once ``after`` SYNCs went out."""

    def __init__(self, bus: can.BusABC, after: int, frames: list[can.Message]) -> None:
        self.bus, self.after, self.frames, self.syncs = bus, after, list(frames), 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.syncs += msg.arbitration_id == 0x080
        self.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.frames and self.syncs > self.after:
            return self.frames.pop(0)
        return self.bus.recv(timeout)


def run_with(frames: list[can.Message], after: int = 100):
    from rig.control.loop import ControlLoop
    cfg = lockstep_config(duration=0.5)
    with runner.rig_bus(cfg, None) as bus:
        result = ControlLoop(cfg, InjectingBus(bus, after, frames)).run()
    return cfg, result


def test_loop_counts_and_logs_error_frames_and_carries_on() -> None:
    cfg, result = run_with([err(ce.ERR_CRTL, data(d1=ce.CRTL_RX_WARNING)),
                            err(ce.ERR_CRTL, data(d1=ce.CRTL_RX_PASSIVE)),
                            err(ce.ERR_CRTL, data(d1=ce.CRTL_RX_PASSIVE))])
    assert result.exit_code == EXIT_OK, result.reason
    c = result.counters
    assert c.error_frames == 3 and c.can_errors == {"error-warning": 1, "error-passive": 2}
    assert c.unknown_frames == 0
    logged = [d["text"] for _, kind, d in result.events if kind == "can_error"]
    assert logged == ["controller: RX errors reached warning level"] + ["controller: RX error-passive"] * 2
    text = format_summary(result, cfg)
    assert "CAN error frames 3: error-passive 2, error-warning 1" in text
    assert "last: controller: RX error-passive" in text


def test_bus_off_stops_the_run_with_the_reason() -> None:
    cfg, result = run_with([err(ce.ERR_BUSOFF)], after=100)
    assert result.exit_code == EXIT_FAULT
    assert result.reason == "CAN controller error: bus-off"
    assert 100 <= result.counters.ticks <= 102
    assert "CAN error frames 1: bus-off 1" in format_summary(result, cfg)


def test_error_frame_with_encoder_class_bits_is_not_a_sample() -> None:
    # class bits RESTARTED|BUSERROR|TRX == 0x190, the encoder's TPDO id: still an error frame
    cfg, result = run_with([err(0x190)] * 3, after=10)
    assert result.exit_code == EXIT_OK, result.reason
    assert result.counters.stale_samples == 0 and result.counters.missed_samples == 0
    assert result.counters.can_errors == {"restarted": 3, "transceiver": 3, "bus-error": 3}
