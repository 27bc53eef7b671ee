"""Hand-built recordings for the MCAP tests (numpy only, seeded)."""

from __future__ import annotations

import numpy as np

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

T0_NS = 1_773_480_125_120_000_000  # 2026-03-14T07:22:05.12Z


def make_recording(
    n: int = 2000,
    *,
    seed: int = 0,
    mag_every: int = 2,
    truth: bool = True,
    extra: bool = True,
    mag: bool = True,
) -> Recording:
    """A recording with irregular times, NaN magnetometer rows, truth with NaN, extras of every kind."""
    rng = np.random.default_rng(seed)
    # 100 Hz with jitter and one gap: strictly increasing, not uniform
    dt = np.full(n, 10_000_000, dtype=np.int64) + rng.integers(-20_000, 20_000, n)
    if n > 10:
        dt[n // 2] = 35_000_000
    t = T0_NS + np.cumsum(dt) - dt[0]
    acc = rng.normal(0.0, 1.0, (n, 3)) + [0.0, 0.0, 9.80665]
    gyr = rng.normal(0.0, 0.2, (n, 3))
    acc[::97] = [1e-300, -0.0, np.inf]  # extreme values must survive too
    m = None
    if mag:
        m = rng.normal(0.0, 30.0, (n, 3)) + [20.0, 5.0, -40.0]
        m[np.arange(n) % mag_every != 0] = np.nan
    tr = None
    if truth:
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        q[5:9] = np.nan
        movement = (np.arange(n) // 100) % 3 != 0
        tr = Truth(
            quat=q,
            movement=movement,
            source="simulator",
            params={
                "gyro_bias_rad_s": [0.01, -0.02, 0.003],
                "hard_iron_ut": [12.0, -4.0, 7.5],
                "note": "Çalışma ğüşiöç",
            },
        )
    ex = {}
    if extra:
        ex = {
            "temp_c": rng.normal(31.0, 0.5, n),
            "status": (np.arange(n) % 7).astype(np.int64),
            "ok": np.arange(n) % 5 != 0,
            "mode": np.array(["run", "rest", "cal"])[np.arange(n) % 3],
        }
    info = SessionInfo(
        session="S012-knee-01",
        subject="S012",
        activity="diz fleksiyonu, oturarak",
        device="O-Motion 9DOF AHRS",
        serial="OM9-00421",
        firmware="3.2.0",
        start_time="2026-03-14T10:22:05.120+03:00",
        start_time_ns=T0_NS,
        source_name="S012.txt",
        source_sha256="ab" * 32,
        nominal_rate_hz=100.0,
        measured_rate_hz=100.0,
        mag_rate_hz=100.0 / mag_every,
        extra={"lab": "İzmir"},
    )
    qc = QCReport(
        rows_read=n + 3,
        rows_kept=n,
        findings=(
            QCFinding(
                "gap",
                "warning",
                "gap of 35 ms",
                count=1,
                lines=(n // 2 + 14,),
                sample_range=(n // 2, n // 2 + 1),
            ),
            QCFinding("skipped_row", "warning", "non-numeric field", count=3, lines=(20, 21, 22)),
        ),
    )
    return Recording(time_ns=t, acc=acc, gyr=gyr, mag=m, info=info, qc=qc, truth=tr, extra=ex)


def make_calibration() -> Calibration:
    mag = MagCalibration(
        method="ellipsoid",
        offset_ut=np.array([12.1, -40.3, 7.7]),
        fitting=np.array([[1.01, 0.02, 0.0], [0.02, 0.98, 0.01], [0.0, 0.01, 1.0]]),
        field_ut=46.8,
        metrics={"norm_std_ut": 0.7, "residual_ut": 0.7, "samples_used": 41230},
    )
    return Calibration(
        mag=mag,
        gyro_bias_rad_s=np.array([0.001, -0.002, 0.0004]),
        gate=GateResult("pass", (), {"residual_ut": 1.0}),
        source={"session": "S012-knee-01", "sha256": "ab" * 32},
    )


def make_orientation(rec: Recording, name: str = "paper", *, full: bool = True, seed: int = 1) -> Orientation:
    rng = np.random.default_rng(seed)
    n = len(rec)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    eul = rng.normal(0, 40, (n, 3))
    eul[::50, 2] = np.nan
    if not full:
        return Orientation(
            filter=name, time_ns=rec.time_ns.copy(), quat=q, euler_deg=eul, heading_available=False
        )
    cov = rng.normal(0, 1e-4, (n, 3, 3))
    return Orientation(
        filter=name,
        time_ns=rec.time_ns.copy(),
        quat=q,
        euler_deg=eul,
        sigma_deg=np.abs(rng.normal(0, 1, (n, 3))),
        cov_rad2=cov,
        gyro_bias_rad_s=rng.normal(0, 1e-3, (n, 3)),
        flags={
            "mag_disturbed": rng.random(n) < 0.1,
            "acc_rejected": rng.random(n) < 0.2,
            "rest": rng.random(n) < 0.5,
        },
        diagnostics={
            "innovation": rng.normal(size=(n, 2, 2)),
            "count": np.arange(n, dtype=np.int32),
            "gate": rng.random(n) < 0.3,
            "s": rng.normal(size=n),
        },
        heading_available=True,
        params={"tau_acc_s": 0.5, "q_angle": 1e-3, "name": "Kalman"},
    )
