"""A minimal WebSocket client (RFC 6455, on the stdlib) speaking Foxglove's
``foxglove.sdk.v1`` protocol to an ``apac run --live`` server on loopback, for the
benchmarks and the live tests."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import subprocess
import time


class WsClient:
    """A blocking WebSocket client (text and binary frames, masked as a client must)."""

    def __init__(self, port: int, timeout: float = 10.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                           "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            chunk = self.sock.recv(4096)
            assert chunk, "closed during the handshake"
            self.buf += chunk
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head
        assert b"foxglove.sdk.v1" in head

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise EOFError("the server closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv(self) -> tuple[int, bytes]:
        """The next data message: (opcode 1 text / 2 binary, payload)."""
        data, first = b"", None
        while True:
            b0, b1 = self._read(2)
            op, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            payload = self._read(n)  # a server does not mask
            if op == 8:
                raise EOFError("close frame")
            if op == 9:  # ping
                self._send(10, payload)
                continue
            if op == 10:
                continue
            first = op if first is None else first
            data += payload
            if b0 & 0x80:
                return first, data

    def _send(self, op: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | op])
        head += (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def send_json(self, msg: dict) -> None:
        self._send(1, json.dumps(msg).encode())

    def close(self) -> None:
        self.sock.close()


def connect(port: int, proc: subprocess.Popen, timeout: float) -> WsClient:
    """A client of the live server on loopback ``port``, retried until it accepts (``proc``,
    the server's process, still running; at most ``timeout`` s)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return WsClient(port)
        except (ConnectionRefusedError, AssertionError):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def until(ws: WsClient, pred, what: str, timeout: float = 10.0):
    """Receive until ``pred(op, payload)`` returns something truthy."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        op, payload = ws.recv()
        v = pred(op, payload)
        if v:
            return v
    raise AssertionError(f"timed out waiting for {what}")


def text_message(op: int, payload: bytes, kind: str) -> dict | None:
    """A text message's JSON if its ``op`` is ``kind``, else None."""
    if op != 1:
        return None
    msg = json.loads(payload)
    return msg if msg.get("op") == kind else None
