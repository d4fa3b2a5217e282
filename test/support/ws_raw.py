"""A WebSocket client that subscribes to every channel of a Foxglove server and then never reads.

Plain sockets (RFC 6455 framing by hand): the handshake with the subprotocol
``foxglove.sdk.v1``, the server's first text messages read until the
``advertise`` of every channel, one ``subscribe`` for all of them, and from then
on nothing is read: the server's data pile up in the kernel's buffers (the
receive buffer is made small first) and then in the server's own queue.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time


def _frame(payload: bytes, opcode: int = 1) -> bytes:
    """One masked client frame (a client must mask)."""
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x80 | opcode])
    if n < 126:
        head += bytes([0x80 | n])
    elif n < 65536:
        head += bytes([0x80 | 126]) + struct.pack('!H', n)
    else:
        head += bytes([0x80 | 127]) + struct.pack('!Q', n)
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def _read_exact(sock: socket.socket, n: int) -> bytes:
    out = b''
    while len(out) < n:
        chunk = sock.recv(n - len(out))
        if not chunk:
            raise ConnectionError('the server closed the connection')
        out += chunk
    return out


def _read_message(sock: socket.socket) -> tuple[int, bytes]:
    b0, b1 = _read_exact(sock, 2)
    n = b1 & 0x7F
    if n == 126:
        n = struct.unpack('!H', _read_exact(sock, 2))[0]
    elif n == 127:
        n = struct.unpack('!Q', _read_exact(sock, 8))[0]
    return b0 & 0x0F, _read_exact(sock, n)


def connect_and_stall(host: str, port: int, *, channels: int, timeout: float = 30.0) -> socket.socket:
    """Connect (retrying until ``timeout``), subscribe to ``channels`` advertised channels, stop reading.

    Returns the socket (close it to disconnect).
    """
    end = time.monotonic() + timeout
    while True:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        try:
            sock.connect((host, port))
            break
        except OSError:
            sock.close()
            if time.monotonic() > end:
                raise
            time.sleep(0.2)
    sock.settimeout(timeout)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f'GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n'
                  f'Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n'
                  'Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n').encode())
    head = b''
    while b'\r\n\r\n' not in head:
        head += _read_exact(sock, 1)
    if b' 101 ' not in head.split(b'\r\n')[0]:
        raise ConnectionError(f'handshake refused: {head.splitlines()[0]!r}')
    ids: set[int] = set()
    while len(ids) < channels:
        opcode, data = _read_message(sock)
        if opcode == 1:
            msg = json.loads(data)
            if msg.get('op') == 'advertise':
                ids |= {c['id'] for c in msg['channels']}
    subs = [{'id': i, 'channelId': c} for i, c in enumerate(sorted(ids))]
    sock.sendall(_frame(json.dumps({'op': 'subscribe', 'subscriptions': subs}).encode()))
    return sock
