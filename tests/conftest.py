"""Shared test set-up: SocketCAN tests skip, with the reason, where the kernel has no CAN."""
from __future__ import annotations

import socket

import pytest


def _socketcan_missing_reason() -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"kernel has no SocketCAN ({exc}); run `bash .ci/socketcan` to use the vcan VM"
    try:
        s.bind(("vcan0",))
    except OSError as exc:
        return f"no vcan0 interface ({exc})"
    finally:
        s.close()
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    reason = _socketcan_missing_reason()
    if reason is None:
        return
    skip = pytest.mark.skip(reason=reason)
    for item in items:
        if "socketcan" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _run_in_a_temporary_directory(tmp_path, monkeypatch):
    """Tests write only to temporary directories: a `rig run` without --out logs to
    ./sessions/, which is then this test's own tmp_path, never the checkout or the user's."""
    monkeypatch.chdir(tmp_path)
