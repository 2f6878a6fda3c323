"""The one-line bus errors against a real kernel CAN stack (the vcan VM): an interface that does
not exist, and one that exists but is down. (No SocketCAN at all is tested on the host itself:
tests/test_bus.py, whose kernel really lacks AF_CAN.)"""
from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator

import pytest

from rig.drivers.bus import BusOpenError, link_is_up, open_bus

pytestmark = pytest.mark.socketcan


@pytest.fixture
def down_vcan() -> Iterator[str]:
    """A vcan of this test alone, created but left down (needs root: the VM is)."""
    if os.geteuid() != 0:
        pytest.skip("needs root to create a vcan interface")
    name = f"vcandn{os.getpid() % 10000}"
    subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], check=True)
    yield name
    subprocess.run(["ip", "link", "delete", name], check=False)


def test_missing_interface_says_how_to_create_it() -> None:
    with pytest.raises(BusOpenError) as info:
        open_bus("vcan9")
    msg = str(info.value)
    assert msg.startswith("no CAN interface vcan9 in this kernel (ENODEV)") and "ip link add dev vcan9 type vcan" in msg
    assert "\n" not in msg


def test_down_interface_says_how_to_bring_it_up(down_vcan) -> None:
    assert link_is_up(down_vcan) is False
    with pytest.raises(BusOpenError, match=rf"^CAN interface {down_vcan} is down: bring it up with "
                                           rf"`sudo ip link set up {down_vcan}`"):
        open_bus(down_vcan)
    subprocess.run(["ip", "link", "set", down_vcan, "up"], check=True)
    assert link_is_up(down_vcan) is True
    open_bus(down_vcan).shutdown()
