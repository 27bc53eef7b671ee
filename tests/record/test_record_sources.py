"""The source layer on its own: pyserial URLs (loop://), UDP listening, bad addresses, reconnect
back-off and the running statistics.
"""

from __future__ import annotations

import socket
import time

import pytest

from omotion.record.sources import FIRST_RETRY_S, Connection, SerialSource, SourceError, open_source


def _read_until(conn: Connection, n: int, timeout_s: float = 5.0) -> bytes:
    out = b""
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        out += conn.read(0.05).data
    return out


def test_pyserial_loop_url_round_trip() -> None:
    src = open_source("loop://")
    assert isinstance(src, SerialSource)
    conn = Connection(src, reconnect_timeout_s=2.0)
    conn.read(0.01)  # opens
    assert conn.is_open
    src._port.write(b"# omotion_format: 1\n0,1,2\n")
    data = _read_until(conn, 26)
    assert data == b"# omotion_format: 1\n0,1,2\n"
    assert conn.stats.bytes == 26 and conn.stats.connects == 1
    conn.close()


def test_udp_listen_receives_datagrams() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    conn = Connection(open_source(f"udp://127.0.0.1:{port}"), reconnect_timeout_s=2.0)
    conn.read(0.01)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(b"10000,0,0,1,0,0,0\n", ("127.0.0.1", port))
        assert _read_until(conn, 18) == b"10000,0,0,1,0,0,0\n"
    finally:
        tx.close()
        conn.close()


@pytest.mark.parametrize("spec", ["tcp://localhost", "tcp://:80", "tcp://host:99999", "udp://:x"])
def test_bad_addresses_are_errors(spec: str) -> None:
    with pytest.raises(SourceError, match="invalid source address|no host"):
        open_source(spec)


def test_unreachable_source_retries_then_gives_up() -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there
    conn = Connection(open_source(f"tcp://127.0.0.1:{port}"), reconnect_timeout_s=0.6)
    t0 = time.monotonic()
    with pytest.raises(SourceError, match="reconnect timeout"):
        while time.monotonic() - t0 < 10:
            conn.read(0.02)
    assert conn.stats.errors >= 2  # retried (first retry after FIRST_RETRY_S), then gave up
    assert FIRST_RETRY_S < 1.0
    assert conn.events[-1].kind == "gave_up"
