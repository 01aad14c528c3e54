"""A socketcand server for a python-can ``virtual`` bus, on loopback only.

socketcand (linux-can) serves a CAN bus over TCP in a text protocol; python-can's
``socketcand`` interface is its client. This server speaks the part of it that
client uses — the ``< hi >`` greeting, ``< open BUS >``, ``< rawmode >``, then
``< send ID DLC B0 B1 … >`` from the client and ``< frame ID SECONDS.MICROS HEX >``
to it — and bridges each client to a virtual bus channel, where the drive
simulator listens. It binds to 127.0.0.1 (or ::1) and nowhere else, and never
sends the UDP discovery beacon a socketcand daemon broadcasts.
"""

from __future__ import annotations

import socket
import threading
import time

import can

__all__ = ["SocketcandServer", "LOOPBACK"]

#: Where the simulator may listen. (python-can's socketcand client connects over IPv4 only.)
LOOPBACK = ("127.0.0.1", "::1", "localhost")


class SocketcandServer:
    """Serve the virtual bus ``channel`` to socketcand clients on ``host:port`` (0: any free port)."""

    def __init__(self, channel: str, host: str = "127.0.0.1", port: int = 0):
        if host not in LOOPBACK:
            raise ValueError(f"the simulator serves loopback only (127.0.0.1 or ::1), not {host!r}")
        family = socket.AF_INET6 if host == "::1" else socket.AF_INET
        self.channel = channel
        self._sock = socket.socket(family, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1" if host == "localhost" else host, port))
        self._sock.listen(4)
        self.host, self.port = self._sock.getsockname()[:2]
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> "SocketcandServer":
        thread = threading.Thread(target=self._accept, name="socketcand-accept", daemon=True)
        thread.start()
        self._threads.append(thread)
        return self

    def stop(self) -> None:
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass

    def _accept(self) -> None:
        self._sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except (socket.timeout, OSError):
                continue
            thread = threading.Thread(target=self._serve, args=(conn,), name="socketcand-client", daemon=True)
            thread.start()
            self._threads.append(thread)

    def _serve(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.5)                    # so that stop() is seen by a silent client's thread
        reader = _Reader(conn, self._stop)
        try:
            conn.sendall(b"< hi >")
            if not (reader.next() or "").startswith("< open "):
                conn.close()
                return
            conn.sendall(b"< ok >")
            if reader.next() != "< rawmode >":
                conn.close()
                return
            # The bus opens after the last "< ok >" is sent: python-can's client reads that
            # reply alone and compares it exactly, so no frame may follow it in the same read.
            conn.sendall(b"< ok >")
            time.sleep(0.05)
            bus = can.Bus(interface="virtual", channel=self.channel)
        except OSError:
            conn.close()
            return
        done = threading.Event()
        forward = threading.Thread(target=self._to_client, args=(bus, conn, done), daemon=True)
        forward.start()
        try:
            while not self._stop.is_set():
                text = reader.next()
                if text is None:
                    break
                msg = _parse_send(text)
                if msg is not None:
                    bus.send(msg)
        except OSError:
            pass
        finally:
            done.set()
            forward.join(timeout=1.0)
            bus.shutdown()
            conn.close()

    def _to_client(self, bus, conn, done) -> None:
        while not done.is_set() and not self._stop.is_set():
            msg = bus.recv(timeout=0.05)
            if msg is None:
                continue
            stamp = time.time()
            ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
            try:
                conn.sendall(f"< frame {ident} {stamp:.6f} {bytes(msg.data).hex().upper()} >".encode("ascii"))
            except OSError:
                return


class _Reader:
    """``< … >`` messages from a socket, one at a time (None when the peer closes or the
    server stops)."""

    def __init__(self, conn, stop):
        self.conn, self.buffer, self.stop = conn, "", stop

    def next(self) -> str | None:
        while ">" not in self.buffer:
            if self.stop.is_set():
                return None
            try:
                chunk = self.conn.recv(4096)
            except socket.timeout:
                continue
            if not chunk:
                return None
            self.buffer += chunk.decode("ascii", "replace")
        end = self.buffer.index(">") + 1
        start = self.buffer.find("<")
        text, self.buffer = self.buffer[start:end], self.buffer[end:]
        return text


def _parse_send(text: str):
    """``< send 123 3 11 22 33 >`` → a can.Message (None if it is not a send)."""
    parts = text.strip("<> ").split()
    if len(parts) < 3 or parts[0] != "send":
        return None
    ident, length = int(parts[1], 16), int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3:3 + length])
    return can.Message(arbitration_id=ident, data=data, is_extended_id=len(parts[1]) > 3)
