"""Hand-built sessions with known truth for the report tests (no dependency on the other stages).

A module of its own (not conftest.py): test folders share the name ``conftest``, so importing from it
would pick another folder's conftest when the whole suite runs.
"""

from __future__ import annotations

import re
import shutil
import zlib

import numpy as np

from omotion.conventions import NS_PER_S, quat_from_euler, quat_rotate, quat_to_euler
from omotion.records import (
    Calibration,
    GateResult,
    MagCalibration,
    Orientation,
    QCFinding,
    QCReport,
    Recording,
    SessionInfo,
    Truth,
)
from omotion.reports.pdf import find_chromium

CHROMIUM = find_chromium()  # the binary the chromium PDF engine would use
PDFTOTEXT = shutil.which("pdftotext")
PDFTOPPM = shutil.which("pdftoppm")


def make_session(
    *,
    duration_s: float = 20.0,
    rate_hz: float = 100.0,
    seed: int = 0,
    subject: str = "S012",
    session: str = "S012-knee-01",
    activity: str = "knee flexion, seated",
    source_name: str = "S012-knee-01.txt",
    pitch_fn=None,
    noise_deg: float = 0.5,
    gap_at_s: float | None = 5.0,
    with_mag: bool = True,
):
    """A recording whose truth pitch is ``pitch_fn(t)`` (default 45 + 40 sin(2π·0.25 t)), yaw 10°, roll 0,
    and two filters' estimates: ``omotion`` (truth + seeded noise, with σ) and ``madgwick`` (truth + 2° on
    roll, no σ). Returns (recording, orientations, calibration).
    """
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    t = np.arange(n) / rate_hz
    time_ns = (1_773_473_000 * NS_PER_S + np.round(t * NS_PER_S)).astype(np.int64)
    if gap_at_s is not None:  # a 0.2 s gap: shift the later samples
        k = int(gap_at_s * rate_hz)
        time_ns[k:] += int(0.2 * NS_PER_S)
    pitch = (45.0 + 40.0 * np.sin(2 * np.pi * 0.25 * t)) if pitch_fn is None else pitch_fn(t)
    roll = np.zeros(n)
    yaw = np.full(n, 10.0)
    q_true = quat_from_euler(np.deg2rad(roll), np.deg2rad(pitch), np.deg2rad(yaw))
    g = 9.80665
    acc = quat_rotate(q_true * np.array([1, -1, -1, -1]), np.tile([0.0, 0.0, g], (n, 1)))
    rate = np.deg2rad(np.gradient(pitch, t))
    gyr = np.column_stack([np.zeros(n), rate, np.zeros(n)]) + 0.001 * rng.standard_normal((n, 3))
    mag = None
    offset = np.array([12.0, -40.0, 7.0])
    fitting = np.diag([1.05, 0.95, 1.0])
    if with_mag:
        m_e = 48.0 * np.array([0.0, np.cos(np.deg2rad(60)), -np.sin(np.deg2rad(60))])
        m_s = quat_rotate(q_true * np.array([1, -1, -1, -1]), np.tile(m_e, (n, 1)))
        mag = m_s @ np.linalg.inv(fitting).T + offset + 0.3 * rng.standard_normal((n, 3))
    info = SessionInfo(
        session=session,
        subject=subject,
        activity=activity,
        device="O-Motion 9DOF AHRS",
        serial="OM9-00421",
        firmware="3.2.0",
        start_time="2026-03-14T10:22:05.120+03:00",
        source_name=source_name,
        source_sha256="ab" * 32,
        nominal_rate_hz=rate_hz,
        measured_rate_hz=rate_hz,
    )
    qc = QCReport(
        rows_read=n + 2,
        rows_kept=n,
        findings=(
            QCFinding("gap", "warning", "gap of 0.2 s", 1, (503,), (500, 501)),
            QCFinding("skipped_row", "warning", "non-numeric field 'x'", 2, (40, 41), (30, 31)),
            QCFinding("saturation", "warning", "gyr_y at range limit", 5, (900,), (900, 905)),
        ),
    )
    truth = Truth(quat=q_true, movement=np.ones(n, dtype=bool), source="simulator")
    rec = Recording(time_ns=time_ns, acc=acc, gyr=gyr, mag=mag, info=info, qc=qc, truth=truth)
    e1 = np.column_stack([roll, pitch, yaw]) + noise_deg * rng.standard_normal((n, 3))
    q1 = quat_from_euler(*np.deg2rad(e1).T)
    flags = {
        "mag_disturbed": (t > 12) & (t < 13),
        "acc_rejected": (t > 2) & (t < 2.5),
        "rest": np.zeros(n, bool),
    }
    o1 = Orientation(
        "omotion", time_ns, q1, np.rad2deg(quat_to_euler(q1)), sigma_deg=np.full((n, 3), 0.6), flags=flags
    )
    e2 = np.column_stack([roll + 2.0, pitch, yaw + 1.0])
    q2 = quat_from_euler(*np.deg2rad(e2).T)
    o2 = Orientation("madgwick", time_ns, q2, np.rad2deg(quat_to_euler(q2)))
    cal = Calibration(
        mag=MagCalibration(
            "ellipsoid",
            offset,
            fitting,
            48.0,
            {
                "norm_std_ut": 0.4,
                "norm_std_pct": 0.8,
                "residual_ut": 0.5,
                "coverage_pct": 71.0,
                "dip_std_deg": 0.7,
                "samples_excluded": 12,
            },
        ),
        gyro_bias_rad_s=np.array([0.001, -0.002, 0.0004]),
        gate=GateResult("pass", (), {"residual_ut": 1.0}),
    )
    return rec, {"omotion": o1, "madgwick": o2}, cal


def protocol_profile(
    levels=(0, 30, 60, 70), hold_s=8.0, move_s=2.0, rate_hz=50.0, yaw_bias=(0.0, 0.25, 1.57, 2.64)
):
    """Truth pitch held at each level; the 'estimate' has a known yaw error per level."""
    t_parts, p_parts, b_parts = [], [], []
    t0 = 0.0
    prev = levels[0]
    for i, (lev, b) in enumerate(zip(levels, yaw_bias, strict=True)):
        if i:
            tt = np.arange(0, move_s, 1 / rate_hz)
            s = tt / move_s
            p_parts.append(prev + (lev - prev) * (3 * s**2 - 2 * s**3))
            b_parts.append(np.full(len(tt), np.nan))
            t_parts.append(t0 + tt)
            t0 += move_s
        tt = np.arange(0, hold_s, 1 / rate_hz)
        p_parts.append(np.full(len(tt), float(lev)))
        b_parts.append(np.full(len(tt), b))
        t_parts.append(t0 + tt)
        t0 += hold_s
        prev = lev
    t = np.concatenate(t_parts)
    pitch = np.concatenate(p_parts)
    bias = np.concatenate(b_parts)
    bias = np.where(np.isnan(bias), 0.0, bias)
    return t, pitch, bias, rate_hz


def pdf_alts(pdf: bytes) -> set[str]:
    """The /Alt strings of a PDF (its streams inflated; literal or UTF-16 hex strings)."""
    chunks = [pdf]
    for m in re.finditer(rb"stream\r?\n(.*?)\r?\nendstream", pdf, re.S):
        try:
            chunks.append(zlib.decompress(m.group(1)))
        except zlib.error:
            pass
    out = set()
    for c in chunks:
        for m in re.finditer(rb"/Alt\s*(\((?:\\.|[^\\)])*\)|<[0-9A-Fa-f]*>)", c):
            s = m.group(1)
            if s[:1] == b"<":
                raw = bytes.fromhex(s[1:-1].decode())
                out.add(raw[2:].decode("utf-16-be") if raw[:2] == b"\xfe\xff" else raw.decode("latin-1"))
            else:
                out.add(re.sub(rb"\\([()\\])", rb"\1", s[1:-1]).decode("latin-1"))
    return out
