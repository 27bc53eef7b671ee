"""Shared helpers of the raw reader/writer tests: small hand-built Recordings and literal files."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from omotion.conventions import DEG, STANDARD_GRAVITY
from omotion.ingest.rawwrite import parse_iso8601_ns
from omotion.records import Recording, SessionInfo

START = "2026-03-14T10:22:05.120+03:00"
START_NS = parse_iso8601_ns(START)[0]

HEADER = """# omotion_format: 1
# device: O-Motion 9DOF AHRS
# serial: OM9-00421
# firmware: 3.2.0
# sample_rate_hz: 100
# acc_unit: g
# gyr_unit: dps
# mag_unit: uT
# start_time: 2026-03-14T10:22:05.120+03:00
# subject: S012
# session: S012-knee-01
# activity: knee flexion, seated
"""
COLUMNS = "time_ms,acc_x,acc_y,acc_z,gyr_x,gyr_y,gyr_z,mag_x,mag_y,mag_z"
#: line number of the first data row of a file made of HEADER + COLUMNS + rows
FIRST_DATA_LINE = HEADER.count("\n") + 2


def rows(n: int, *, period_ms: float = 10.0, start_ms: float = 0.0) -> list[str]:
    """n clean data rows (10 fields, '.' decimals) at 100 Hz."""
    out = []
    for i in range(n):
        t = start_ms + i * period_ms
        out.append(f"{t:.2f},0.0123,-0.0044,1.0012,0.12,-0.05,0.33,21.3,-3.2,-40.1")
    return out


def literal(
    tmp_path: Path,
    body_rows: list[str],
    *,
    header: str = HEADER,
    columns: str = COLUMNS,
    name: str = "rec.txt",
    end: str = "\n",
) -> Path:
    p = tmp_path / name
    p.write_text(header + columns + "\n" + "\n".join(body_rows) + end, encoding="utf-8")
    return p


def quantized_recording(
    n: int = 50,
    *,
    seed: int = 0,
    mag: bool = True,
    mag_nan_every: int = 0,
    rate_hz: float = 100.0,
    decimals: int = 6,
    start_ns: int = START_NS,
) -> Recording:
    """A Recording whose values are exactly representable at ``decimals`` digits in g, dps and µT.

    Times are on a whole-microsecond grid, so every variant (time_ms, timestamp_us) is exact.
    """
    rng = np.random.default_rng(seed)
    scale = 10.0**decimals  # k / 10**d is the double nearest the decimal (correctly rounded division)
    period_us = int(round(1e6 / rate_hz))
    time_ns = start_ns + np.arange(n, dtype=np.int64) * period_us * 1000
    acc_g = np.round(rng.normal([0, 0, 1], 0.3, size=(n, 3)) * scale) / scale
    gyr_dps = np.round(rng.normal(0, 50, size=(n, 3)) * scale) / scale
    mag_ut = np.round(rng.normal([20, -3, -40], 5, size=(n, 3)) * scale) / scale
    m = None
    if mag:
        m = mag_ut.copy()
        if mag_nan_every:
            m[np.arange(n) % mag_nan_every == 1] = np.nan
    info = SessionInfo(
        session="S012-knee-01",
        subject="Öğrenci-Şule",
        activity="diz bükme, oturarak (ığüşöç)",
        device="O-Motion 9DOF AHRS",
        serial="OM9-00421",
        firmware="3.2.0",
        start_time=START,
        start_time_ns=START_NS,
        nominal_rate_hz=rate_hz,
    )
    return Recording(time_ns=time_ns, acc=acc_g * STANDARD_GRAVITY, gyr=gyr_dps * DEG, mag=m, info=info)
