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

__all__ = ["SocketcandServer", "LOOPBACK", "MAX_CLIENTS", "MAX_MESSAGE"]

#: Where the simulator may listen. (python-can's socketcand client connects over IPv4 only.)
LOOPBACK = ("127.0.0.1", "::1", "localhost")
#: Clients served at once; a further connection is closed at once (each client costs two threads).
MAX_CLIENTS = 8
#: Longest ``< … >`` message read [characters]: a classic CAN frame in rawmode is under 50
#: (``< send 1FFFFFFF 8 …8 bytes… >``); a client that sends more without a ``>`` is cut off.
MAX_MESSAGE = 256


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
        self._clients = threading.BoundedSemaphore(MAX_CLIENTS)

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
            if not self._clients.acquire(blocking=False):
                conn.close()                    # full: as a socketcand daemon refuses its n+1-th client
                continue
            thread = threading.Thread(target=self._serve_one, args=(conn,), name="socketcand-client", daemon=True)
            thread.start()
            self._threads = [t for t in self._threads if t.is_alive()] + [thread]

    def _serve_one(self, conn: socket.socket) -> None:
        try:
            self._serve(conn)
        finally:
            self._clients.release()            # before the client sees its connection close
            conn.close()

    def _serve(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.5)                    # so that stop() is seen by a silent client's thread
        reader = _Reader(conn, self._stop)
        try:
            conn.sendall(b"< hi >")
            if not (reader.next() or "").startswith("< open "):
                return
            conn.sendall(b"< ok >")
            if reader.next() != "< rawmode >":
                return
            # The bus opens after the last "< ok >" is sent: python-can's client reads that
            # reply alone and compares it exactly, so no frame may follow it in the same read.
            conn.sendall(b"< ok >")
            time.sleep(0.05)
            bus = can.Bus(interface="virtual", channel=self.channel)
        except OSError:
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
    """``< … >`` messages from a socket, one at a time (None when the peer closes, the server
    stops, or a message runs past :data:`MAX_MESSAGE` characters without its ``>``)."""

    def __init__(self, conn, stop):
        self.conn, self.buffer, self.stop = conn, "", stop

    def next(self) -> str | None:
        end = self.buffer.find(">")
        while end < 0:
            if self.stop.is_set() or len(self.buffer) > MAX_MESSAGE:
                return None
            try:
                chunk = self.conn.recv(4096)
            except socket.timeout:
                continue
            if not chunk:
                return None
            text = chunk.decode("ascii", "replace")
            found = text.find(">")                  # only the new chunk is scanned
            end = len(self.buffer) + found if found >= 0 else -1
            self.buffer += text
        start = self.buffer.find("<", 0, end)
        text, self.buffer = self.buffer[max(start, 0):end + 1], self.buffer[end + 1:]
        return text


def _parse_send(text: str):
    """``< send 123 3 11 22 33 >`` → a can.Message; None if it is not a well-formed send (an
    identifier, a length 0–8 and that many bytes, all hex), which the server drops."""
    parts = text.strip("<> ").split()
    if len(parts) < 3 or parts[0] != "send":
        return None
    try:
        ident, length = int(parts[1], 16), int(parts[2], 16)
        data = bytes(int(b, 16) for b in parts[3:])
    except ValueError:
        return None
    extended = len(parts[1]) > 3
    if not (0 <= ident <= (0x1FFFFFFF if extended else 0x7FF)) or not 0 <= length <= 8 or len(data) != length:
        return None
    return can.Message(arbitration_id=ident, data=data, is_extended_id=extended)
