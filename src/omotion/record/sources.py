"""One interface over the byte streams a device can arrive on, with a keep-open reconnect loop.

Sources (``open_source``): a serial port (``/dev/ttyUSB0``, ``COM3``, a pseudo-terminal) or any
pyserial URL (``socket://host:port``, ``rfc2217://...``, ``loop://``) through pyserial;
``tcp://host:port`` (connect; a plain socket, see :class:`TcpSource`); ``udp://[host]:port``
(listen on the port).

:class:`Connection` keeps a source open: a lost connection (cable pulled, TCP reset, port vanished)
is retried with back-off (first retry after :data:`FIRST_RETRY_S`, doubling up to
:data:`MAX_RETRY_S`) for ``reconnect_timeout_s``; each (re)connection gets a new number so the
reader knows where a stream restarts mid-line. Running statistics (bytes, reads, errors, connects)
and the connection events are kept for the session's ``omotion.record`` metadata.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass, field
from typing import Protocol

from ..errors import OmotionError

__all__ = [
    "SourceError",
    "ConnectionLost",
    "Source",
    "open_source",
    "Connection",
    "ConnectionEvent",
    "SourceStats",
    "FIRST_RETRY_S",
    "MAX_RETRY_S",
]

#: Delay before the first reconnection attempt (the issue asks for a retry within 1 s).
FIRST_RETRY_S = 0.2
#: Longest delay between two reconnection attempts.
MAX_RETRY_S = 2.0
#: Largest read from a source in one call.
READ_SIZE = 1 << 16


class SourceError(OmotionError):
    """A source cannot be opened (bad address, no such port) or was lost for good."""


class ConnectionLost(Exception):
    """The open source stopped delivering (EOF, reset, port vanished): reconnect."""


class Source(Protocol):
    """A byte stream: ``open``, ``read`` (``b""`` when nothing arrived in ``timeout_s``), ``close``."""

    description: str

    def open(self) -> None: ...

    def read(self, timeout_s: float) -> bytes: ...

    def close(self) -> None: ...


class SerialSource:
    """A serial port or pyserial URL (``socket://``, ``loop://``, ``rfc2217://``...)."""

    def __init__(self, url: str, baud: int = 115200) -> None:
        self.url = url
        self.baud = baud
        self.description = url
        self._port = None

    def open(self) -> None:
        import serial

        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0.05)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ConnectionLost(str(exc)) from exc

    def read(self, timeout_s: float) -> bytes:
        import serial

        port = self._port
        if port is None:
            raise ConnectionLost("not open")
        try:
            port.timeout = timeout_s
            data = port.read(1)
            if data:
                waiting = port.in_waiting
                if waiting:
                    data += port.read(min(waiting, READ_SIZE))
            return data
        except (serial.SerialException, OSError) as exc:
            raise ConnectionLost(str(exc)) from exc

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:  # noqa: BLE001 - a vanished port may fail to close; it is gone anyway
                pass
            self._port = None


class _SocketSource:
    """What :class:`TcpSource` and :class:`UdpSource` share: the address, the socket, a read with a
    timeout (``b""`` when nothing arrived, :class:`ConnectionLost` on a socket error) and ``close``.
    """

    scheme = ""

    def __init__(self, host: str, port: int) -> None:
        self.host, self.port = host, port
        self.description = f"{self.scheme}://{host}:{port}"
        self._sock: socket.socket | None = None

    def _receive(self, sock: socket.socket) -> bytes:
        raise NotImplementedError

    def read(self, timeout_s: float) -> bytes:
        if self._sock is None:
            raise ConnectionLost("not open")
        self._sock.settimeout(timeout_s)
        try:
            return self._receive(self._sock)
        except TimeoutError:
            return b""
        except OSError as exc:
            raise ConnectionLost(str(exc)) from exc

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class TcpSource(_SocketSource):
    """A TCP client (``tcp://host:port``). Not pyserial's ``socket://``: that one discards the bytes
    already received when it opens (``reset_input_buffer``), which loses a device's header.
    """

    scheme = "tcp"

    def open(self) -> None:
        try:
            s = socket.create_connection((self.host, self.port), timeout=2.0)
        except OSError as exc:
            raise ConnectionLost(f"cannot connect to {self.host}:{self.port}: {exc}") from exc
        s.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        self._sock = s

    def _receive(self, sock: socket.socket) -> bytes:
        data = sock.recv(READ_SIZE)
        if not data:
            raise ConnectionLost("connection closed by the peer")
        return data


class UdpSource(_SocketSource):
    """Datagrams received on ``host:port`` (a listener: the device sends to us)."""

    scheme = "udp"

    def open(self) -> None:
        try:
            s = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, self.port))
        except OSError as exc:
            raise ConnectionLost(str(exc)) from exc
        self._sock = s

    def _receive(self, sock: socket.socket) -> bytes:
        data, _ = sock.recvfrom(READ_SIZE)
        return data


def _host_port(
    rest: str, spec: str, *, default_host: str | None = None, allow_zero: bool = False
) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    low = 0 if allow_zero else 1
    if not sep or not port.isdigit() or not (low <= int(port) < 65536):
        raise SourceError(
            "invalid source address",
            where=spec,
            expected=f"HOST:PORT with a port {low}..65535",
            found=repr(rest),
        )
    if not host:
        if default_host is None:
            raise SourceError("no host", where=spec, expected="tcp://HOST:PORT", found=repr(rest))
        host = default_host
    return host, int(port)


def open_source(spec: str, *, baud: int = 115200) -> Source:
    """The :class:`Source` for ``spec`` (not opened yet).

    ``tcp://host:port`` connects; ``udp://[host]:port`` listens (host
    defaults to all interfaces); anything else is given to pyserial (a port name or a pyserial URL).
    """
    if spec.startswith("tcp://"):
        host, port = _host_port(spec[6:], spec)
        return TcpSource(host, port)
    if spec.startswith("udp://"):
        host, port = _host_port(spec[6:], spec, default_host="0.0.0.0")
        return UdpSource(host, port)
    if not spec:
        raise SourceError(
            "no source", expected="a serial port, tcp://HOST:PORT, udp://:PORT or a pyserial URL"
        )
    return SerialSource(spec, baud)


@dataclass
class SourceStats:
    """Running statistics of a connection."""

    bytes: int = 0
    reads: int = 0
    lines: int = 0  # counted by the reader of the stream
    errors: int = 0  # failed reads and failed (re)connection attempts
    connects: int = 0

    def to_dict(self) -> dict[str, int]:
        return {
            "bytes": self.bytes,
            "reads": self.reads,
            "lines": self.lines,
            "errors": self.errors,
            "connects": self.connects,
        }


@dataclass(frozen=True)
class ConnectionEvent:
    """``connected`` / ``lost`` / ``gave_up`` at host time ``time_ns`` (UTC epoch ns)."""

    kind: str
    time_ns: int
    connection: int
    detail: str = ""

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "time_ns": self.time_ns,
            "connection": self.connection,
            "detail": self.detail,
        }


@dataclass
class Chunk:
    """Bytes read from connection number ``connection`` (1, 2, ... one per (re)connection) at host
    time ``time_ns``.
    """

    data: bytes
    connection: int
    time_ns: int


@dataclass
class Connection:
    """Keeps ``source`` open: reconnects with back-off for ``reconnect_timeout_s`` after a loss.

    :meth:`read` never raises while a reconnection is still allowed; it raises :class:`SourceError`
    once the source has been away (or open but silent) for longer than ``reconnect_timeout_s`` (also
    at the start: the device may be plugged in after the recorder started).
    """

    source: Source
    reconnect_timeout_s: float = 60.0
    stats: SourceStats = field(default_factory=SourceStats)
    events: list[ConnectionEvent] = field(default_factory=list)
    connection: int = 0
    _open: bool = False
    _down_since: float | None = None
    _next_try: float = 0.0
    _delay: float = FIRST_RETRY_S
    _last_error: str = ""
    _last_data: float = 0.0

    def _try_open(self, now: float) -> None:
        if self._down_since is None:
            self._down_since = now
        try:
            self.source.open()
        except ConnectionLost as exc:
            self.stats.errors += 1
            self._last_error = str(exc)
            if now - self._down_since >= self.reconnect_timeout_s:
                self.events.append(ConnectionEvent("gave_up", time.time_ns(), self.connection, str(exc)))
                raise SourceError(
                    f"source unreachable for {now - self._down_since:.1f} s (reconnect timeout)",
                    where=self.source.description,
                    expected=f"a device that answers within {self.reconnect_timeout_s:g} s",
                    found=str(exc),
                ) from None
            self._next_try = now + self._delay
            self._delay = min(2 * self._delay, MAX_RETRY_S)
            return
        self._open = True
        self._last_data = now
        self._down_since = None
        self._delay = FIRST_RETRY_S
        self.connection += 1
        self.stats.connects += 1
        self.events.append(ConnectionEvent("connected", time.time_ns(), self.connection))

    def read(self, timeout_s: float = 0.05) -> Chunk:
        """Bytes that arrived within ``timeout_s`` (possibly none)."""
        if not self._open:
            now = time.monotonic()
            if now >= self._next_try:
                self._try_open(now)
            if not self._open:
                time.sleep(max(0.0, min(timeout_s, self._next_try - time.monotonic())))
                return Chunk(b"", self.connection, time.time_ns())
        try:
            data = self.source.read(timeout_s)
        except ConnectionLost as exc:
            self.stats.errors += 1
            self.source.close()
            self._open = False
            now = time.monotonic()
            self._down_since = now
            self._next_try = now + FIRST_RETRY_S
            self._delay = FIRST_RETRY_S
            self.events.append(ConnectionEvent("lost", time.time_ns(), self.connection, str(exc)))
            return Chunk(b"", self.connection, time.time_ns())
        t = time.time_ns()
        now = time.monotonic()
        if data:
            self.stats.bytes += len(data)
            self.stats.reads += 1
            self._last_data = now
        elif now - self._last_data > self.reconnect_timeout_s:
            # open but silent (a peer that accepts and sends nothing): as good as gone
            self.events.append(ConnectionEvent("gave_up", t, self.connection, "no data"))
            raise SourceError(
                f"no data for {now - self._last_data:.1f} s (reconnect timeout)",
                where=self.source.description,
                expected=f"a device that sends within {self.reconnect_timeout_s:g} s",
                found="an open connection without data",
            )
        return Chunk(data, self.connection, t)

    @property
    def is_open(self) -> bool:
        return self._open

    def close(self) -> None:
        self.source.close()
        self._open = False
