"""Recorder speed: CPU at 100 Hz and the highest sustained rate without loss, beside the floor.

Run as ``python benchmarks/bench_record.py [--speeds 100 200 400]``. The device emulator
(:mod:`omotion.record.emulator`, a simulated figure-8 session at 100 Hz) streams over TCP on
loopback from this process; the reader runs in a child process whose CPU time (user + system,
``psutil``) is measured over the streaming window only (not its start-up imports):

- ``omotion record`` (the recorder: journal, decoding, order, clock, MCAP with fsyncs);
- the floor: a plain pyserial read-lines loop writing each line to a text file (chunked reads split
  at line ends: pyserial's own ``readline`` reads byte by byte and tops out near 1,000 lines/s here,
  too slow to be a floor).

At ``--speed 1`` (real time, 100 samples/s) the table gives CPU % of one core (target: recorder
≤ 5 %). At ``--speed X`` the emulator sends 100·X samples/s; a rate is *sustained* when the emulator
achieved ≥ 95 % of it (TCP slows a sender whose reader falls behind) and the reader kept every
sample (target: recorder sustained at ≥ 10,000 samples/s, speed 100). Numbers are printed, never
asserted: the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 100.0

FLOOR = r"""
import sys, serial
port = serial.serial_for_url("socket://" + sys.argv[1][6:], timeout=5)
n = 0
buf = b""
with open(sys.argv[2], "wb") as out:
    while True:
        try:
            data = port.read(max(1, port.in_waiting))
        except serial.SerialException:
            break
        if not data:
            break
        buf += data
        *lines, buf = buf.split(b"\n")
        out.write(b"".join(line + b"\n" for line in lines))
        n += len(lines)
print(n)
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _case(reader: str, speed: float, session_s: float, tmp: Path) -> dict:
    import psutil

    from omotion.record.emulator import Emulator

    emu = Emulator(motion="figure8", duration_s=session_s, rate_hz=RATE_HZ, speed=speed, hold_s=0.5)
    addr = emu.bind_tcp()
    out = tmp / f"{reader}-{speed:g}"
    record_s = session_s - 1.0
    if reader == "recorder":
        cmd = [
            sys.executable,
            "-c",
            "from omotion.cli.main import cli; cli()",
            "record",
            addr,
            "-o",
            str(out),
            "--duration",
            f"{record_s:g}",
            "-q",
            "--session",
            "b",
            "--reconnect-timeout",
            "5",
        ]
    else:
        out.mkdir(parents=True)
        cmd = [sys.executable, "-c", FLOOR, addr, str(out / "lines.txt")]
    done = threading.Event()
    th = threading.Thread(target=lambda: (emu.run(accept_timeout_s=120), done.set()), daemon=True)
    th.start()
    child = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc = psutil.Process(child.pid)
    while not emu.t0_ns and child.poll() is None:
        time.sleep(0.005)
    c0 = proc.cpu_times()
    w0 = time.monotonic()
    stream_t0 = emu.t0_ns
    # the streaming window: until the recorder has its samples (it stops at --duration) or the stream ends
    end_wall = w0 + record_s / speed
    while child.poll() is None and not done.is_set() and time.monotonic() < end_wall:
        time.sleep(0.01)
    try:
        c1 = proc.cpu_times()
    except psutil.NoSuchProcess:
        c1 = c0
    w1 = time.monotonic()
    stdout, stderr = child.communicate(timeout=600)
    th.join(120)
    emu.close()
    cpu = (c1.user + c1.system) - (c0.user + c0.system)
    window = max(w1 - w0, 1e-9)
    # samples the emulator sent within the recorded span, and the time it took to send them
    sent = sum(1 for i in emu.truth_ns if i < record_s * RATE_HZ)
    # wall time the emulator took for the whole stream (TCP slows it down when the reader falls behind)
    send_s = (emu.last_sent_wall_ns - stream_t0) / 1e9
    n_stream = emu.last_sent_sample + 1
    if reader == "recorder":
        from omotion.mcap import read_session

        if child.returncode != 0:
            raise RuntimeError(f"recorder failed ({child.returncode}): {stderr.decode()[-500:]}")
        kept = len(read_session(out / "b.mcap"))
    else:
        kept = sum(1 for ln in (out / "lines.txt").read_bytes().split(b"\n") if ln[:1].isdigit())
        kept = min(kept, sent)
    target = RATE_HZ * speed
    achieved = n_stream / send_s if send_s > 0 else float("nan")
    return {
        "reader": reader,
        "speed": speed,
        "target": target,
        "achieved": achieved,
        "cpu_pct": 100 * cpu / window,
        "sent": sent,
        "kept": kept,
        "sustained": achieved >= 0.95 * target and kept >= sent,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", help="unused (run_all passes it)")
    ap.add_argument("--speeds", type=float, nargs="+", default=[100.0, 200.0])
    ap.add_argument("--realtime-s", type=float, default=12.0, help="length of the real-time (100 Hz) session")
    ap.add_argument("--fast-wall-s", type=float, default=3.0, help="wall seconds of each fast session")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        plan = [(1.0, args.realtime_s)] + [(s, max(12.0, s * args.fast_wall_s)) for s in args.speeds]
        for speed, session_s in plan:
            for reader in ("recorder", "floor"):
                r = _case(reader, speed, session_s, tmp)
                rows.append(r)
                print(
                    f"  {reader:<9} speed {speed:>5g}: {r['achieved']:9.0f} samples/s, "
                    f"CPU {r['cpu_pct']:5.1f} %, "
                    f"kept {r['kept']}/{r['sent']}",
                    flush=True,
                )
    print()
    print(
        f"{'reader':<22} {'target /s':>10} {'achieved /s':>12} {'CPU % core':>11} {'kept/sent':>14} "
        f"{'sustained':>10}"
    )
    for r in rows:
        name = "omotion record" if r["reader"] == "recorder" else "pyserial lines (floor)"
        print(
            f"{name:<22} {r['target']:>10.0f} {r['achieved']:>12.0f} {r['cpu_pct']:>11.1f} "
            f"{r['kept']:>7}/{r['sent']:<6} {'yes' if r['sustained'] else 'NO':>10}"
        )
    best = max((r["achieved"] for r in rows if r["reader"] == "recorder" and r["sustained"]), default=0.0)
    rt = next(r for r in rows if r["reader"] == "recorder" and r["speed"] == 1.0)
    print(
        f"\nrecorder at 100 Hz: {rt['cpu_pct']:.1f} % of one core (target <= 5 %); "
        "highest sustained no-loss rate "
        f"measured: {best:.0f} samples/s (target >= 10,000)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
