"""A minimal Foxglove WebSocket protocol (v1) client for the live-view tests, on `websockets`.

It speaks the protocol's JSON control messages (serverInfo, advertise, subscribe, status,
getParameters/setParameters/parameterValues) and its binary message-data frames (opcode 1:
subscription id u32, log time u64 ns, payload), as the Foxglove app does.
"""
from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import websockets

from rig.session.live import SUBPROTOCOLS

RIG = [sys.executable, "-m", "rig.cli"]
MESSAGE_DATA = struct.Struct("<BIQ")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_rig(tmp_path: Path, port: int, *args: str) -> subprocess.Popen:
    """`rig run --live 127.0.0.1:PORT ARGS`, waiting (up to 120 s) for a client before it starts."""
    return subprocess.Popen([*RIG, "run", "--quiet", "--live", f"127.0.0.1:{port}", "--live-wait", "120", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)


@dataclass
class Received:
    log_time: int
    data: dict[str, Any]


@dataclass
class Client:
    ws: Any
    channels: dict[str, int] = field(default_factory=dict)      # topic → channel id
    subs: dict[int, str] = field(default_factory=dict)          # subscription id → topic
    messages: dict[str, list[Received]] = field(default_factory=dict)
    statuses: list[dict[str, Any]] = field(default_factory=list)
    parameter_values: list[dict[str, Any]] = field(default_factory=list)
    server_info: dict[str, Any] = field(default_factory=dict)
    closed: bool = False

    @classmethod
    async def connect(cls, port: int, proc: subprocess.Popen | None = None, timeout: float = 120.0) -> "Client":
        """Connect once the rig's writer process listens (retrying until ``timeout``; ``proc``: give up
        early when that rig process has exited)."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=list(SUBPROTOCOLS),
                                              max_size=None)
                break
            except OSError:
                if (proc is not None and proc.poll() is not None) or time.monotonic() > deadline:
                    raise AssertionError(f"rig exited or never listened on port {port}: "
                                         f"{proc.stderr.read() if proc is not None and proc.poll() is not None else ''}")
                await asyncio.sleep(0.05)
        client = cls(ws)
        await client.until(lambda c: bool(c.channels) and bool(c.server_info), timeout)
        return client

    def _handle(self, m: str | bytes) -> None:
        if isinstance(m, bytes):
            op, sub, log_time = MESSAGE_DATA.unpack_from(m)
            if op == 1:
                topic = self.subs[sub]
                self.messages.setdefault(topic, []).append(Received(log_time, json.loads(m[MESSAGE_DATA.size:])))
            return
        d = json.loads(m)
        op = d["op"]
        if op == "serverInfo":
            self.server_info = d
        elif op == "advertise":
            self.channels.update({c["topic"]: c["id"] for c in d["channels"]})
        elif op == "status":
            self.statuses.append(d)
        elif op == "parameterValues":
            self.parameter_values.append(d)

    async def until(self, done, timeout: float = 120.0) -> None:
        """Read messages until ``done(self)`` (or the server closes: then ``closed``)."""
        deadline = time.monotonic() + timeout
        while not done(self):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError("timed out waiting for the live server")
            try:
                m = await asyncio.wait_for(self.ws.recv(), remaining)
            except websockets.ConnectionClosed:
                self.closed = True
                return
            self._handle(m)

    async def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sid = len(self.subs) + 1
            self.subs[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def set_parameters(self, request_id: str, **values: Any) -> None:
        params = [{"name": k.replace("__", "."), "value": v} for k, v in values.items()]
        await self.ws.send(json.dumps({"op": "setParameters", "parameters": params, "id": request_id}))

    async def get_parameters(self, request_id: str, *names: str) -> None:
        await self.ws.send(json.dumps({"op": "getParameters", "parameterNames": list(names), "id": request_id}))

    @property
    def ended(self) -> bool:
        """The run's final /live/state message has arrived (or the server closed)."""
        return self.closed or any(m.data.get("final") for m in self.messages.get("/live/state", []))

    async def read_to_the_end(self, timeout: float = 300.0) -> None:
        """Read until the run's final state message, then leave (the server stops once we have)."""
        await self.until(lambda c: c.ended, timeout)
        await self.ws.close()

    def reply(self, request_id: str) -> dict[str, Any] | None:
        return next((p for p in self.parameter_values if p.get("id") == request_id), None)

    def abort(self) -> None:
        """Drop the TCP connection without a close handshake (a crashed or unplugged client)."""
        self.ws.transport.abort()
