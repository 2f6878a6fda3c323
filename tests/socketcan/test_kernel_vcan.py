"""Plain python-can against the kernel's SocketCAN stack on vcan0/vcan1.

These pin down the kernel/python-can behaviour that `rig` relies on.  They need a
kernel with vcan (run `bash .ci/socketcan`, which runs them in the vcan VM); where
SocketCAN is missing tests/conftest.py skips them with the reason.

No sleeping-and-hoping: every "this frame must NOT arrive" check is closed by a
sentinel frame that must arrive, sent after the frames under test.  A vcan send()
delivers the frame to every receiving socket's queue before it returns (vcan
echoes it back through netif_rx in the sender's context), so a sentinel sent
later is queued behind anything that was going to arrive.  RECV_TIMEOUT is only
ever waited out when a test is about to fail (the guest CPU is emulated, slow).
"""
from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

pytestmark = pytest.mark.socketcan

CHANNEL = "vcan0"
OTHER_CHANNEL = "vcan1"
RECV_TIMEOUT = 10.0  # s; generous: only reached on failure
SENTINEL_ID = 0x7AB


def _bus(channel: str = CHANNEL, **kwargs) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=channel, **kwargs)


@pytest.fixture
def make_bus() -> Iterator:
    buses: list[can.BusABC] = []

    def make(channel: str = CHANNEL, **kwargs) -> can.BusABC:
        bus = _bus(channel, **kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()


def _recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(timeout=RECV_TIMEOUT)
    assert msg is not None, f"nothing received on {bus.channel_info} within {RECV_TIMEOUT} s"
    return msg


def _recv_until_sentinel(bus: can.BusABC, sentinel_id: int = SENTINEL_ID) -> list[can.Message]:
    """All frames received before the (standard-id) sentinel; the sentinel must arrive."""
    got: list[can.Message] = []
    while True:
        msg = _recv(bus)
        if msg.arbitration_id == sentinel_id and not msg.is_extended_id and not msg.is_error_frame:
            return got
        got.append(msg)
        assert len(got) < 1000, "runaway receive"


def _sentinel() -> can.Message:
    return can.Message(arbitration_id=SENTINEL_ID, is_extended_id=False, data=b"\xee")


def _key(msg: can.Message) -> tuple:
    return (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame, msg.dlc, bytes(msg.data))


# ------------------------------------------------------------------ (a) tx -> rx


@pytest.mark.parametrize(
    "msg",
    [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(range(8))),
        can.Message(arbitration_id=0x001, is_extended_id=False, data=b""),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"\x01\x02\x03"),
        can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\xde\xad\xbe\xef"),
        can.Message(arbitration_id=0x321, is_extended_id=False, is_remote_frame=True, dlc=4),
    ],
    ids=["std-dlc8", "std-dlc0", "std-dlc3", "ext-dlc4", "rtr-dlc4"],
)
def test_frame_sent_on_one_bus_is_received_on_another(make_bus, msg: can.Message) -> None:
    tx, rx = make_bus(), make_bus()
    tx.send(msg)
    got = _recv(rx)
    assert got.arbitration_id == msg.arbitration_id
    assert got.is_extended_id == msg.is_extended_id
    assert got.is_remote_frame == msg.is_remote_frame
    assert got.dlc == msg.dlc
    assert bytes(got.data) == bytes(msg.data)
    assert not got.is_error_frame and not got.is_fd
    # python-can derives is_rx from MSG_DONTROUTE, which the kernel sets on every
    # frame that originated on this host -- on vcan that is every frame, so is_rx
    # is False even for frames sent by another socket: do not rely on is_rx here.
    assert got.is_rx is False
    assert got.channel == CHANNEL
    assert got.timestamp > 0


def test_frames_arrive_in_order(make_bus) -> None:
    tx, rx = make_bus(), make_bus()
    sent = [can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=i.to_bytes(2, "big"))
            for i in range(50)]
    for m in sent:
        tx.send(m)
    tx.send(_sentinel())
    assert [_key(m) for m in _recv_until_sentinel(rx)] == [_key(m) for m in sent]


def test_vcan0_and_vcan1_are_separate_buses(make_bus) -> None:
    tx0, rx1, rx0 = make_bus(CHANNEL), make_bus(OTHER_CHANNEL), make_bus(CHANNEL)
    tx1 = make_bus(OTHER_CHANNEL)
    tx0.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b"\x00"))
    assert _recv(rx0).arbitration_id == 0x55  # it was on vcan0 ...
    tx1.send(_sentinel())
    assert _recv_until_sentinel(rx1) == []  # ... and never on vcan1


# ------------------------------------------------------------- (b) kernel filters


def test_kernel_receive_filter_drops_other_ids(make_bus) -> None:
    allowed = (0x123, 0x456)
    rx = make_bus(
        can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in allowed + (SENTINEL_ID,)]
    )
    assert rx._is_filtered, "python-can fell back to software filtering: kernel filter not applied"
    tx = make_bus()
    frames = [
        (0x100, False),
        (0x123, False),
        (0x124, False),  # differs in the lowest bit
        (0x523, False),  # differs in a high bit
        (0x123, True),  # same low bits, but extended: "extended": False must reject it
        (0x456, False),
        (0x7FF, False),
        (0x456, True),
        (0x123, False),
    ]
    for n, (can_id, ext) in enumerate(frames):
        tx.send(can.Message(arbitration_id=can_id, is_extended_id=ext, data=bytes([n])))
    tx.send(_sentinel())
    got = [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in _recv_until_sentinel(rx)]
    want = [(i, e, bytes([n])) for n, (i, e) in enumerate(frames) if i in allowed and not e]
    assert got == want


def test_kernel_filter_with_mask_passes_a_range(make_bus) -> None:
    # can_id 0x120, mask 0x7F0: accepts 0x120..0x12F only
    rx = make_bus(can_filters=[{"can_id": 0x120, "can_mask": 0x7F0, "extended": False},
                               {"can_id": SENTINEL_ID, "can_mask": 0x7FF, "extended": False}])
    tx = make_bus()
    ids = [0x11F, 0x120, 0x125, 0x12F, 0x130, 0x020, 0x320]
    for i in ids:
        tx.send(can.Message(arbitration_id=i, is_extended_id=False, data=b""))
    tx.send(_sentinel())
    assert [m.arbitration_id for m in _recv_until_sentinel(rx)] == [0x120, 0x125, 0x12F]


def test_set_filters_at_runtime(make_bus) -> None:
    rx, tx = make_bus(), make_bus()
    rx.set_filters([{"can_id": 0x200, "can_mask": 0x7FF, "extended": False},
                    {"can_id": SENTINEL_ID, "can_mask": 0x7FF, "extended": False}])
    for i in (0x1FF, 0x200, 0x201):
        tx.send(can.Message(arbitration_id=i, is_extended_id=False, data=b""))
    tx.send(_sentinel())
    assert [m.arbitration_id for m in _recv_until_sentinel(rx)] == [0x200]
    rx.set_filters(None)  # back to "pass everything"
    tx.send(can.Message(arbitration_id=0x1FF, is_extended_id=False, data=b""))
    assert _recv(rx).arbitration_id == 0x1FF


# ------------------------------------------------------------- (c) own messages


def test_bus_does_not_receive_its_own_frames_by_default(make_bus) -> None:
    a, b = make_bus(), make_bus()  # receive_own_messages=False is the default
    a.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"\x01"))
    assert _recv(b).arbitration_id == 0x10  # it was delivered (to everyone) by now
    b.send(_sentinel())
    assert _recv_until_sentinel(a) == [], "bus saw its own frame"


def test_receive_own_messages_true_sees_own_frames(make_bus) -> None:
    a, b = make_bus(receive_own_messages=True), make_bus()
    a.send(can.Message(arbitration_id=0x11, is_extended_id=False, data=b"\x02"))
    assert _recv(b).arbitration_id == 0x11
    b.send(_sentinel())
    own = _recv_until_sentinel(a)
    assert [(m.arbitration_id, bytes(m.data)) for m in own] == [(0x11, b"\x02")]
    assert own[0].is_rx is False


# ------------------------------------------------------------ (d) error frames
#
# vcan has no controller, so the kernel never *generates* an error frame on it
# (only real CAN drivers do, via can_dev: bus-off, error-passive, ack errors...).
# What can be tested deterministically is *delivery*: a frame carrying CAN_ERR_FLAG
# sent on vcan (python-can: Message(is_error_frame=True)) is echoed back by vcan and
# dispatched by af_can on the error-mask list (CAN_RAW_ERR_FILTER), independently of
# the id filters (CAN_RAW_FILTER).  python-can sets CAN_RAW_ERR_FILTER to all error
# classes unless ignore_rx_error_frames=True.

CAN_ERR_CRTL = 0x00000004  # linux/can/error.h: controller problems, details in data[1]
CAN_ERR_CRTL_RX_OVERFLOW = 0x01


def _error_frame() -> can.Message:
    return can.Message(arbitration_id=CAN_ERR_CRTL, is_extended_id=False, is_error_frame=True,
                       data=bytes([0, CAN_ERR_CRTL_RX_OVERFLOW, 0, 0, 0, 0, 0, 0]))


def test_error_frames_are_delivered_by_default(make_bus) -> None:
    tx, rx = make_bus(), make_bus()  # ignore_rx_error_frames=False is the default
    tx.send(_error_frame())
    tx.send(_sentinel())
    got = _recv_until_sentinel(rx)
    assert len(got) == 1
    assert got[0].is_error_frame
    assert got[0].arbitration_id & 0x1FFFFFFF == CAN_ERR_CRTL  # error class bits
    assert got[0].data[1] == CAN_ERR_CRTL_RX_OVERFLOW


def test_error_frames_bypass_id_filters(make_bus) -> None:
    rx = make_bus(can_filters=[{"can_id": SENTINEL_ID, "can_mask": 0x7FF, "extended": False}])
    tx = make_bus()
    tx.send(_error_frame())
    tx.send(_sentinel())
    got = _recv_until_sentinel(rx)
    assert [m.is_error_frame for m in got] == [True]


def test_error_frames_dropped_when_ignored(make_bus) -> None:
    tx, rx = make_bus(), make_bus(ignore_rx_error_frames=True)
    tx.send(_error_frame())
    tx.send(can.Message(arbitration_id=0x42, is_extended_id=False, data=b""))
    tx.send(_sentinel())
    assert [(m.arbitration_id, m.is_error_frame) for m in _recv_until_sentinel(rx)] == [(0x42, False)]


# ------------------------------------------- interface down/up (for fault handling)
#
# Pinned on a private vcan so vcan0/vcan1 are never disturbed.  Needs root (the
# vcan VM runs the tests as root).  Kernel semantics (net/can/raw.c raw_notify):
# NETDEV_DOWN sets sk_err=ENETDOWN on every socket bound to the interface; the
# next send() OR recv() on that socket -- whichever comes first, even after the
# link is up again -- raises it once.  While down, send() keeps failing with
# ENETDOWN (can_send), recv() just times out.  After `up` the same Bus works again.


@pytest.fixture
def private_vcan() -> Iterator[str]:
    import os
    import subprocess

    if os.geteuid() != 0:
        pytest.skip("needs root to create a vcan interface")
    name = f"vcant{os.getpid() % 10000}"
    subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], check=True)
    subprocess.run(["ip", "link", "set", name, "up"], check=True)
    yield name
    subprocess.run(["ip", "link", "delete", name], check=False)


def _ip_link_set(name: str, state: str) -> None:
    import subprocess

    subprocess.run(["ip", "link", "set", name, state], check=True)


def _assert_can_errno(exc_info: pytest.ExceptionInfo, code: int, prefix: str) -> None:
    exc = exc_info.value
    assert type(exc) is can.CanOperationError
    assert exc.error_code == code
    assert isinstance(exc.__cause__, OSError) and exc.__cause__.errno == code
    assert str(exc).startswith(prefix), str(exc)


def test_link_down_and_up(make_bus, private_vcan: str) -> None:
    import errno

    tx, rx = make_bus(private_vcan), make_bus(private_vcan)
    tx.send(can.Message(arbitration_id=0x1, is_extended_id=False, data=b""))
    assert _recv(rx).arbitration_id == 0x1

    _ip_link_set(private_vcan, "down")
    with pytest.raises(can.CanOperationError) as ei:
        rx.recv(timeout=RECV_TIMEOUT)  # the pending ENETDOWN wakes recv at once
    _assert_can_errno(ei, errno.ENETDOWN, "Error receiving: Network is down")
    assert rx.recv(timeout=0.2) is None  # reported once; then: nothing arrives
    for _ in range(2):  # pending sk_err, then can_send()'s own check: same error
        with pytest.raises(can.CanOperationError) as ei:
            tx.send(can.Message(arbitration_id=0x2, is_extended_id=False, data=b""))
        _assert_can_errno(ei, errno.ENETDOWN, "Failed to transmit: Network is down")

    _ip_link_set(private_vcan, "up")
    tx.send(can.Message(arbitration_id=0x3, is_extended_id=False, data=b""))
    assert _recv(rx).arbitration_id == 0x3  # same Bus objects work again

    # down+up while nobody calls: the error is still pending on both sockets
    _ip_link_set(private_vcan, "down")
    _ip_link_set(private_vcan, "up")
    with pytest.raises(can.CanOperationError) as ei:
        tx.send(can.Message(arbitration_id=0x4, is_extended_id=False, data=b""))
    _assert_can_errno(ei, errno.ENETDOWN, "Failed to transmit: Network is down")
    with pytest.raises(can.CanOperationError) as ei:
        rx.recv(timeout=RECV_TIMEOUT)
    _assert_can_errno(ei, errno.ENETDOWN, "Error receiving: Network is down")
    tx.send(can.Message(arbitration_id=0x5, is_extended_id=False, data=b""))
    assert _recv(rx).arbitration_id == 0x5


def test_flooding_an_unread_socket_never_fails_the_sender(make_bus) -> None:
    # vcan loops frames back synchronously and never stops its queue, so the tx
    # queue cannot fill and send() never raises ENOBUFS; an unread receiver just
    # drops silently once its SO_RCVBUF (212992 B: ~278 frames) is full.
    tx, unread, reader = make_bus(), make_bus(), make_bus()
    n = 500
    for i in range(n):
        tx.send(can.Message(arbitration_id=0x300, is_extended_id=False, data=i.to_bytes(2, "big")))
        assert _recv(reader).data == bytearray(i.to_bytes(2, "big"))  # a reading socket loses nothing
    # the full queue would drop a sentinel too: make room for it by reading one frame
    queued = [_recv(unread)]
    tx.send(_sentinel())
    queued += _recv_until_sentinel(unread)
    assert 100 < len(queued) < n
    assert [int.from_bytes(m.data, "big") for m in queued] == list(range(len(queued)))  # oldest kept
