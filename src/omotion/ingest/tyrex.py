"""Reader for the Inria Tyrex smartphone magnetometer-calibration recordings (``calib_mag_*`` folders).

Layout (``tyrex_magcal/README.md``): whitespace-separated text files without a header, one sample per
line, time in seconds in the first column.

* Android (``android/calib_mag_Nexus5_d*``): ``magnetometer.txt`` is the *uncalibrated* field
  ``t mx my mz bx by bz`` (µT, plus Android's running hard-iron estimate ``b``, ignored here);
  ``magnetometer-calibrated.txt`` is ``t mx my mz`` (µT); ``accelerometer.txt`` in m/s²;
  ``gyroscope.txt`` uncalibrated rate ``t gx gy gz dx dy dz`` (rad/s, plus the drift estimate, ignored).
  Time is seconds since ``record.properties`` ``StartTime`` (UTC epoch seconds).
* iOS (``ios/calib_mag_iPhone*``): ``magnetometer.txt`` raw ``t mx my mz`` (µT);
  ``magnetometer-calibrated.txt`` ``t mx my mz accuracy``; ``accelerometer.txt`` in g (iOS reports
  the specific force with the opposite sign to Android: at rest flat it reads ``z = -1 g``; it is
  negated here so that +g is on the up axis as omotion's convention says); ``gyroscope.txt`` rad/s.
  Time is seconds since boot; the absolute date is unknown, so ``time_ns`` counts from boot.
  iOS repeats identical consecutive magnetometer values (the sensor was not re-read): those repeats are
  dropped and counted in the QC report.

The :class:`~omotion.records.Recording` returned has the magnetometer's time base: accelerometer and
gyroscope are linearly interpolated onto the magnetometer times (they run faster), so that every row has
all nine channels and the dip angle can be computed per magnetometer sample. Magnetometer samples
outside the span of the accelerometer or gyroscope are dropped.
"""

from __future__ import annotations

import configparser
from pathlib import Path

import numpy as np

from ..conventions import NS_PER_S, STANDARD_GRAVITY
from ..errors import IngestError
from ..records import FindingKind, QCFinding, QCReport, Recording, SessionInfo


def _load(path: Path, min_cols: int) -> np.ndarray:
    if not path.is_file():
        raise IngestError("file missing", where=str(path), expected="a Tyrex whitespace text file")
    try:
        a = np.loadtxt(path, ndmin=2)
    except ValueError as exc:
        raise IngestError(f"not a numeric whitespace table: {exc}", where=str(path)) from exc
    if a.shape[0] < 2 or a.shape[1] < min_cols:
        raise IngestError(
            "too few rows or columns",
            where=str(path),
            expected=f">= 2 rows of >= {min_cols} columns",
            found=f"shape {a.shape}",
        )
    if not np.isfinite(a[:, :min_cols]).all():
        bad = int(np.flatnonzero(~np.isfinite(a[:, :min_cols]).all(axis=1))[0]) + 1
        raise IngestError("NaN or inf value", where=f"{path}:{bad}")
    return a


def _increasing(t: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep rows with strictly increasing time (sort first: the files are time ordered already)."""
    order = np.argsort(t, kind="stable")
    t, xyz = t[order], xyz[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    return t[keep], xyz[keep]


def _interp(t_new: np.ndarray, t: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t_new, t, xyz[:, i]) for i in range(3)])


def read_tyrex_magcal(folder: str | Path) -> tuple[Recording, np.ndarray, np.ndarray]:
    """Read one ``calib_mag_*`` folder.

    Parameters
    ----------
    folder
        A ``calib_mag_*`` folder of the Tyrex dataset (Android or iOS layout, detected from its files).

    Returns
    -------
    recording : Recording
        On the raw magnetometer's time base: ``mag`` (N, 3) raw µT, ``acc`` (N, 3) m/s² (+g up),
        ``gyr`` (N, 3) rad/s (uncalibrated on Android), sensor frame of the phone.
    os_time_ns : numpy.ndarray
        (M,) int64 ns, the times of the operating system's calibrated magnetometer stream, on the
        same clock as ``recording.time_ns``.
    os_mag_ut : numpy.ndarray
        (M, 3) µT, that calibrated stream (the peer a calibration should beat).

    Raises
    ------
    IngestError
        When a file is missing, not numeric, or the folder is neither layout.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise IngestError("folder not found", where=str(folder), expected="a Tyrex calib_mag_* folder")
    android = (folder / "record.properties").is_file()
    ios = (folder / "description.txt").is_file()
    if not (android or ios):
        raise IngestError(
            "not a Tyrex calib_mag folder",
            where=str(folder),
            expected="record.properties (Android) or description.txt (iOS)",
            found=", ".join(sorted(p.name for p in folder.iterdir())) or "an empty folder",
        )
    findings: list[QCFinding] = []
    parser = configparser.ConfigParser()
    info_extra: dict[str, str] = {}
    if android:
        parser.read(folder / "record.properties", encoding="utf-8")
        t0_s = float(parser.get("Time", "StartTime", fallback="0"))
        device = " ".join(
            x
            for x in (
                parser.get("Device", "Manufacturer", fallback=""),
                parser.get("Device", "Model", fallback=""),
            )
            if x
        )
        info_extra["os_version"] = parser.get("Device", "OSVersion", fallback="")
        acc_scale = 1.0
    else:
        parser.read(folder / "description.txt", encoding="utf-8")
        info_extra["boot_time_s"] = parser.get("Time", "BootTime", fallback="")
        t0_s = 0.0
        model = folder.name.split("iPhone")[-1].split("_")[0] if "iPhone" in folder.name else ""
        device = f"Apple iPhone {model}" if model else "Apple iOS device"
        acc_scale = -STANDARD_GRAVITY  # g, sign flipped to +g up

    mag = _load(folder / "magnetometer.txt", 4)
    acc = _load(folder / "accelerometer.txt", 4)
    gyr = _load(folder / "gyroscope.txt", 4)
    cal = _load(folder / "magnetometer-calibrated.txt", 4)

    t_mag, m = _increasing(mag[:, 0], mag[:, 1:4])
    if ios:
        same = np.concatenate([[False], (np.diff(m, axis=0) == 0).all(axis=1)])
        if same.any():
            findings.append(
                QCFinding(
                    kind=FindingKind.REPEATED_VALUE,
                    severity="info",
                    count=int(same.sum()),
                    message=f"{int(same.sum())} magnetometer rows repeat the previous "
                    "values exactly (stale iOS reads): dropped",
                )
            )
            t_mag, m = t_mag[~same], m[~same]
    t_acc, a = _increasing(acc[:, 0], acc[:, 1:4] * acc_scale)
    t_gyr, g = _increasing(gyr[:, 0], gyr[:, 1:4])
    inside = (t_mag >= max(t_acc[0], t_gyr[0])) & (t_mag <= min(t_acc[-1], t_gyr[-1]))
    if (~inside).any():
        findings.append(
            QCFinding(
                kind=FindingKind.OUTSIDE_IMU_SPAN,
                severity="info",
                count=int((~inside).sum()),
                message=f"{int((~inside).sum())} magnetometer rows outside the "
                "accelerometer/gyroscope time span: dropped",
            )
        )
    t_mag, m = t_mag[inside], m[inside]
    if len(t_mag) < 2:
        raise IngestError(
            "fewer than 2 magnetometer rows overlap the accelerometer and gyroscope", where=str(folder)
        )
    a_i = _interp(t_mag, t_acc, a)
    g_i = _interp(t_mag, t_gyr, g)
    t_cal, mc = _increasing(cal[:, 0], cal[:, 1:4])

    def to_ns(t: np.ndarray) -> np.ndarray:
        return np.round((t + t0_s) * NS_PER_S).astype(np.int64)

    time_ns = to_ns(t_mag)
    rate = float(NS_PER_S / np.median(np.diff(time_ns)))
    info = SessionInfo(
        session=folder.name,
        device=device,
        source_name=folder.name,
        source_format="tyrex",
        start_time_ns=int(time_ns[0]) if android else 0,
        measured_rate_hz=rate,
        mag_rate_hz=rate,
        extra=info_extra,
    )
    rec = Recording(
        time_ns=time_ns,
        acc=a_i,
        gyr=g_i,
        mag=m,
        info=info,
        qc=QCReport(rows_read=len(mag), rows_kept=len(t_mag), findings=tuple(findings)),
    )
    return rec, to_ns(t_cal), mc
