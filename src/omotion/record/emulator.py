"""A device emulator: streams a simulated O-Motion session as the device would, for tests and demos.

The session comes from the simulator (imported lazily from wherever it lives) and is rendered by the
raw writer (:func:`omotion.ingest.write_raw`, ``timestamp_us`` variant): the header lines, the column
row, one line per sample. Lines leave at real time, or ``speed`` times faster, over a TCP server
(``tcp://127.0.0.1:PORT``: the session starts when the first client connects) or a pseudo-terminal
(``pty``: its slave path is the serial port to record from; the session starts when a reader
configures the port, as pyserial does when it opens one).

Faults (:func:`parse_faults`, ``drop,garbage,disconnect,restart,wrap,noheader,drift=300ppm``):

=============  =====================================================================================
drop           about 1 % of the sample lines are not sent (counter gaps)
garbage        about every 200th line is preceded by line noise (random non-numeric bytes, some NUL)
               and one in four noise bursts lands mid-line (that line is malformed)
disconnect     the connection is closed at 40 % of the session and 0.5 s of samples are lost while it
               is down (TCP only: a pseudo-terminal cannot come back under the same path)
restart        at 60 % the device restarts: its header again, the counter from 0
wrap           the counter starts 1 s before 2**32, so it wraps
noheader       the header and column row are not sent (a recorder that connects mid-stream)
drift=Xppm     the device counter runs X ppm fast (its crystal); the true times stay the simulator's
=============  =====================================================================================

The emulator records what it sent (``sent``: the bytes, per connection) and the truth of every
sample line (``truth``: host UTC ns at which each sample was measured, i.e. sent).
"""

from __future__ import annotations

import os
import random
import re
import select
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError

__all__ = ["Faults", "parse_faults", "Emulator", "render_session"]


@dataclass(frozen=True)
class Faults:
    """Injected faults (see the module docstring)."""

    drop: bool = False
    garbage: bool = False
    disconnect: bool = False
    restart: bool = False
    wrap: bool = False
    noheader: bool = False
    drift_ppm: float = 0.0


_FAULT_NAMES = ("drop", "garbage", "disconnect", "restart", "wrap", "noheader")


def parse_faults(text: str | None) -> Faults:
    """``"drop,garbage,disconnect,restart,wrap,noheader,drift=300ppm"`` → :class:`Faults`."""
    kw: dict[str, object] = {}
    for item in filter(None, (x.strip() for x in (text or "").split(","))):
        if item in _FAULT_NAMES:
            kw[item] = True
            continue
        m = re.fullmatch(r"drift=([+-]?\d+(?:\.\d*)?)(?:ppm)?", item)
        if m:
            kw["drift_ppm"] = float(m.group(1))
            continue
        raise ConfigError(
            "unknown fault",
            where="--faults",
            expected=", ".join(_FAULT_NAMES) + ", drift=Xppm",
            found=repr(item),
        )
    return Faults(**kw)  # type: ignore[arg-type]


def _simulate():
    """The simulator's ``simulate`` function (imported on first use: numpy-heavy)."""
    from ..simulation import simulate

    return simulate


def render_session(recording, counter_start: int = 0) -> tuple[list[bytes], list[bytes], str]:
    """The header lines (``#`` lines, column row) and sample lines of ``recording`` as the raw writer
    renders it with a ``timestamp_us`` counter from ``counter_start``, and the start_time written.
    """
    from ..ingest import RawVariant, write_raw

    with tempfile.TemporaryDirectory() as d:
        p = write_raw(
            recording,
            Path(d) / "s.txt",
            RawVariant(time_column="timestamp_us", timestamp_us_start=counter_start),
        )
        data = p.read_bytes()
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    k = next(i for i, ln in enumerate(lines) if not ln.startswith(b"#"))
    start = next(ln for ln in lines[:k] if ln.startswith(b"# start_time:")).split(b":", 1)[1].strip().decode()
    return lines[: k + 1], lines[k + 1 :], start


@dataclass
class _Item:
    t_s: float  # true session time of the sample (when it is sent)
    data: bytes  # the bytes to send (a line with its "\n", noise...)
    sample: int = -1  # index of the sample line (-1: not a sample)
    event: str = ""  # "disconnect" / "restart" marker


@dataclass
class Emulator:
    """Streams one simulated session. Build it, ``bind_tcp()`` or ``open_pty()``, then ``run()``.

    Parameters
    ----------
    motion, duration_s, rate_hz, seed
        Passed to the simulator (``sensor="typical"``).
    speed
        Session seconds per wall second (1: real time).
    faults
        What to inject.
    """

    motion: str = "figure8"
    duration_s: float = 10.0
    rate_hz: float = 100.0
    seed: int = 0
    speed: float = 1.0
    faults: Faults = field(default_factory=Faults)
    session: str | None = None
    hold_s: float = 0.5
    sent: list[bytearray] = field(default_factory=list)
    truth_ns: dict[int, int] = field(default_factory=dict)
    t0_ns: int = 0
    dropped_writes: int = 0
    last_sent_wall_ns: int = 0
    last_sent_sample: int = -1
    _server: socket.socket | None = None
    _pty: tuple[int, int] | None = None
    address: str = ""

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ConfigError("invalid --speed", expected="a positive number", found=repr(self.speed))
        sim = _simulate()
        self.recording = sim(
            self.motion,
            duration_s=self.duration_s,
            sample_rate_hz=self.rate_hz,
            seed=self.seed,
            session=self.session,
        )
        self._rng = random.Random(self.seed + 7919)
        self._render()

    # -- the plan ------------------------------------------------------------------------------------
    def _render(self) -> None:
        """Render the lines once (the raw writer and pandas are slow to start; the plan is not)."""
        f = self.faults
        rec = self.recording
        n = len(rec)
        c0 = 2**32 - 1_000_000 if f.wrap else 0
        header, lines, _ = render_session(rec, c0)
        self._restart_at = restart_at = int(0.6 * n) if f.restart else n
        header2: list[bytes] = []
        if f.restart:
            # after the restart: the counter from 0, a new start_time (the instant of that sample)
            tail = type(rec)(
                rec.time_ns[restart_at:],
                rec.acc[restart_at:],
                rec.gyr[restart_at:],
                None if rec.mag is None else rec.mag[restart_at:],
                rec.info,
            )
            header2, lines2, _ = render_session(tail, 0)
            lines = lines[:restart_at] + lines2
        if f.drift_ppm:
            scale = 1.0 + f.drift_ppm * 1e-6
            out = []
            for i, ln in enumerate(lines):
                base = 0 if i >= restart_at else c0
                head, sep, rest = ln.partition(b",")
                rel = (int(head) - base) % 2**32
                out.append(str((base + round(rel * scale)) % 2**32).encode() + sep + rest)
            lines = out
        self._header, self._header2, self._lines = header, header2, lines

    def _plan(self, start_ns: int) -> list[_Item]:
        from ..ingest.rawwrite import format_iso8601_ns

        f = self.faults
        rec = self.recording
        n = len(rec)
        t_s = (rec.time_ns - rec.time_ns[0]) / 1e9
        restart_at = self._restart_at
        lines = self._lines

        def stamped(hdr: list[bytes], t_ns: int) -> list[bytes]:
            return [
                re.sub(rb"^# start_time: .*$", b"# start_time: " + format_iso8601_ns(t_ns).encode(), h)
                for h in hdr
            ]

        header = stamped(self._header, start_ns)
        header2: list[bytes] = []
        if f.restart:
            header2 = stamped(self._header2, start_ns + int(rec.time_ns[restart_at] - rec.time_ns[0]))
        self.headers_sent = (header, header2)  # with the start_time of this run
        items: list[_Item] = []
        if not f.noheader:
            items += [_Item(0.0, h + b"\n") for h in header]
        drop_every = 100
        disc_at = int(0.4 * n) if f.disconnect else -1
        for i in range(n):
            if i == restart_at and f.restart:
                items += [
                    _Item(float(t_s[i]), h + b"\n", event="restart" if j == 0 else "")
                    for j, h in enumerate(header2)
                ]
            if i == disc_at:
                items.append(_Item(float(t_s[i]), b"", event="disconnect"))
            if f.drop and i > 5 and self._rng.randrange(drop_every) == 0:
                continue
            data = lines[i] + b"\n"
            if f.garbage and i > 5 and self._rng.randrange(200) == 0:
                # not numeric: noise that leaves a line numeric cannot be told from data by anyone
                noise = bytes(
                    self._rng.choice(b"\x00\xff\xfe\x13\x7f!%&ABCxyz~")
                    for _ in range(self._rng.randrange(3, 40))
                )
                if self._rng.randrange(4) == 0:
                    cut = self._rng.randrange(1, len(data) - 1)
                    data = data[:cut] + noise.replace(b"\n", b"") + data[cut:]
                else:
                    data = noise + b"\n" + data
            items.append(_Item(float(t_s[i]), data, sample=i))
        return items

    # -- transports ----------------------------------------------------------------------------------
    def bind_tcp(self, host: str = "127.0.0.1", port: int = 0) -> str:
        """Listen on ``host:port`` (0: any free port); returns ``tcp://host:port``."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
        s.listen(1)
        self._server = s
        self.address = f"tcp://{host}:{s.getsockname()[1]}"
        return self.address

    def open_pty(self) -> str:
        """A pseudo-terminal in raw mode; returns its slave path (the serial port to record from)."""
        import pty
        import termios
        import tty

        master, slave = pty.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._pty = (master, slave)
        self._pty_attrs = termios.tcgetattr(slave)
        self.address = os.ttyname(slave)
        return self.address

    def _accept(self, timeout_s: float | None) -> socket.socket | None:
        assert self._server is not None
        self._server.settimeout(timeout_s)
        try:
            conn, _ = self._server.accept()
        except (TimeoutError, BlockingIOError):
            return None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sent.append(bytearray())
        return conn

    # -- the run -------------------------------------------------------------------------------------
    def run(self, *, accept_timeout_s: float = 30.0, stop=None) -> None:
        """Stream the session once (TCP: from the first client's connection on); ``stop()`` → True ends it."""
        conn = None
        if self._server is not None:
            conn = self._accept(accept_timeout_s)
            if conn is None:
                raise TimeoutError(f"{self.address}: no client within {accept_timeout_s} s")
        elif self._pty is None:
            raise RuntimeError("Emulator.run: call bind_tcp() or open_pty() first")
        else:
            self._wait_for_reader(accept_timeout_s)
            self.sent.append(bytearray())
        start_wall = time.time_ns()
        items = self._plan(start_wall)
        self.t0_ns = start_wall
        # the monotonic origin of the sending schedule is start_wall, not the end of the planning
        t0 = time.monotonic() - (time.time_ns() - start_wall) / 1e9
        down_until = -1.0
        i = 0
        try:
            while i < len(items):
                if stop is not None and stop():
                    break
                now_s = (time.monotonic() - t0) * self.speed
                batch = bytearray()
                while i < len(items) and items[i].t_s <= now_s:
                    it = items[i]
                    i += 1
                    if it.event == "disconnect" and conn is not None:
                        if batch:
                            self._send(conn, bytes(batch))
                            batch.clear()
                        conn.close()
                        conn = None
                        down_until = it.t_s + 0.5
                        continue
                    if conn is None and self._server is not None:
                        if it.t_s < down_until:
                            continue  # the device streams on while nobody listens
                        conn = self._accept(0.0)
                        if conn is None:
                            continue
                    if it.sample >= 0:
                        self.truth_ns[it.sample] = start_wall + round(it.t_s * 1e9)
                        self.last_sent_wall_ns = time.time_ns()
                        self.last_sent_sample = it.sample
                    batch += it.data
                if batch:
                    if self._server is not None and conn is None:
                        pass
                    else:
                        self._send(conn, bytes(batch))
                if i < len(items):
                    wait = (items[i].t_s - (time.monotonic() - t0) * self.speed) / self.speed
                    if wait > 0:
                        time.sleep(min(wait, 0.05))
            end = time.monotonic() + self.hold_s
            while time.monotonic() < end and not (stop is not None and stop()):
                time.sleep(0.01)
        finally:
            if conn is not None:
                conn.close()
            if self._server is not None:  # the device is gone: connections are refused
                self._server.close()
                self._server = None

    def _wait_for_reader(self, timeout_s: float) -> None:
        """Wait until a reader configures the pseudo-terminal (pyserial does when it opens a port), then
        a little longer: pyserial discards the input buffer just after (``reset_input_buffer``).
        """
        import termios

        slave = self._pty[1]  # type: ignore[index]
        end = time.monotonic() + timeout_s
        while termios.tcgetattr(slave) == self._pty_attrs:
            if time.monotonic() > end:
                raise TimeoutError(f"{self.address}: no reader within {timeout_s} s")
            time.sleep(0.005)
        time.sleep(0.1)

    def _send(self, conn: socket.socket | None, data: bytes) -> None:
        if conn is not None:
            try:
                conn.sendall(data)
            except OSError:
                return  # the client went away: the device streams on
            self.sent[-1] += data
            return
        master = self._pty[0]  # type: ignore[index]
        view = memoryview(data)
        deadline = time.monotonic() + 1.0
        while view:
            try:
                n = os.write(master, view)
            except BlockingIOError:
                if time.monotonic() > deadline:  # nobody reads: a device's bytes are lost
                    self.dropped_writes += len(view)
                    return
                select.select([], [master], [], 0.01)
                continue
            self.sent[-1] += view[:n]
            view = view[n:]

    def close(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None
        if self._pty is not None:
            for fd in self._pty:
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._pty = None

    def truth_array(self) -> tuple[np.ndarray, np.ndarray]:
        """(sample indices (M,), host UTC ns (M,)) of the sample lines sent."""
        idx = np.array(sorted(self.truth_ns), dtype=np.int64)
        return idx, np.array([self.truth_ns[i] for i in idx], dtype=np.int64)


def serve_cli(
    serve: str,
    *,
    motion: str,
    duration_s: float | None,
    rate_hz: float,
    seed: int,
    speed: float,
    faults: str | None,
    session: str | None,
    as_json: bool,
) -> None:
    """``omotion simulate --serve``: print the address, stream the session, say what was sent."""
    import json
    import signal
    import sys

    import click

    emu = Emulator(
        motion=motion,
        duration_s=duration_s,
        rate_hz=rate_hz,
        seed=seed,
        speed=speed,
        faults=parse_faults(faults),
        session=session,
    )
    if serve == "pty":
        addr = emu.open_pty()
    elif serve.startswith("tcp://"):
        from .sources import _host_port

        host, port = _host_port(serve[6:], serve, allow_zero=True)  # 0: any free port (printed)
        addr = emu.bind_tcp(host, port)
    else:
        raise ConfigError("invalid --serve", expected="tcp://HOST:PORT or pty", found=repr(serve))
    stopped = []
    signal.signal(signal.SIGTERM, lambda *_: stopped.append(1))
    click.echo(addr)
    sys.stdout.flush()
    click.echo(
        f"emulator: {len(emu.recording)} samples of {motion} at {rate_hz:g} Hz, speed {speed:g}; "
        f"waiting for the recorder on {addr}",
        err=True,
    )
    try:
        emu.run(accept_timeout_s=3600.0, stop=lambda: bool(stopped))
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
    sent = sum(len(b) for b in emu.sent)
    info = {
        "address": addr,
        "samples_sent": len(emu.truth_ns),
        "bytes_sent": sent,
        "t0_ns": emu.t0_ns,
        "connections": len(emu.sent),
    }
    if as_json:
        click.echo(json.dumps(info))
    else:
        click.echo(
            f"emulator: sent {info['samples_sent']} samples ({sent} bytes) over {info['connections']} "
            "connection(s)",
            err=True,
        )
