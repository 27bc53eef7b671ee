"""Reader of BROAD benchmark trials (HDF5; Laidig et al., Data 6(7):72, 2021, CC BY 4.0).

Each trial file holds ``imu_acc`` (N, 3) m/s², ``imu_gyr`` (N, 3) rad/s, ``imu_mag`` (N, 3) µT (already
SI/µT, so no conversion), ``opt_quat`` (N, 4) wxyz sensor → ENU (NaN where optical tracking was lost),
``movement`` (N,) bool, and the attribute ``sampling_rate`` (285.714 Hz). There is no time dataset:
``time_ns`` is built from the sampling rate, starting at 0 (``round(i · 1e9 / rate)``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..config import file_sha256
from ..conventions import NS_PER_S
from ..errors import IngestError
from ..records import FindingKind, QCFinding, QCReport, Recording, SessionInfo, Truth

__all__ = ["read_broad"]

_REQUIRED = {"imu_acc": 3, "imu_gyr": 3, "imu_mag": 3, "opt_quat": 4}


def read_broad(path: str | os.PathLike[str]) -> Recording:
    """Read one BROAD trial into a Recording with optical truth.

    Parameters
    ----------
    path
        A BROAD ``*.hdf5`` trial file (opened read-only).

    Returns
    -------
    Recording
        ``acc`` (N, 3) m/s², ``gyr`` (N, 3) rad/s, ``mag`` (N, 3) µT, sensor frame; ``time_ns``
        (N,) int64 from 0 at the file's sampling rate; ``truth`` = ``Truth(quat=opt_quat,
        movement=movement, source="optical")``; ``info.session`` the trial's file stem.

    Raises
    ------
    IngestError
        Not an HDF5 file, a dataset missing or of the wrong shape, no valid sampling rate.
    """
    import h5py

    path = Path(path)
    name = path.name
    if not path.is_file():
        raise IngestError("BROAD trial not found", where=str(path), expected="an existing .hdf5 file")
    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        raise IngestError(
            "not an HDF5 file",
            where=name,
            expected="a BROAD trial (.hdf5)",
            found=str(exc).split("(")[0].strip() or "unreadable file",
        ) from exc
    with fh:
        keys = sorted(fh.keys())
        arrays: dict[str, np.ndarray] = {}
        for key, width in _REQUIRED.items():
            if key not in fh:
                raise IngestError(
                    f"dataset {key} missing",
                    where=name,
                    expected="datasets " + ", ".join(_REQUIRED) + ", movement",
                    found=", ".join(keys) or "none",
                )
            a = np.asarray(fh[key][()], dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != width:
                raise IngestError(
                    f"dataset {key} has the wrong shape",
                    where=name,
                    expected=f"(N, {width})",
                    found=str(a.shape),
                )
            arrays[key] = a
        n = len(arrays["imu_acc"])
        for key, a in arrays.items():
            if len(a) != n:
                raise IngestError(
                    f"dataset {key} has a different length",
                    where=name,
                    expected=f"{n} rows",
                    found=f"{len(a)} rows",
                )
        movement = (
            np.asarray(fh["movement"][()], dtype=bool).ravel() if "movement" in fh else np.ones(n, bool)
        )
        if len(movement) != n:
            raise IngestError(
                "dataset movement has a different length",
                where=name,
                expected=f"{n} rows",
                found=f"{len(movement)} rows",
            )
        rate = fh.attrs.get("sampling_rate")
        description = fh.attrs.get("info", "")
        if isinstance(description, bytes):
            description = description.decode("utf-8", errors="replace")
    try:
        rate = float(np.asarray(rate).ravel()[0])
    except (TypeError, ValueError, IndexError):
        rate = float("nan")
    if not (np.isfinite(rate) and rate > 0):
        raise IngestError(
            "no valid sampling_rate attribute", where=name, expected="a positive rate in Hz", found=repr(rate)
        )
    if n < 2:
        raise IngestError("too few samples", where=name, expected="at least 2", found=str(n))

    findings = []
    imu_bad = ~np.isfinite(np.hstack([arrays["imu_acc"], arrays["imu_gyr"], arrays["imu_mag"]])).all(axis=1)
    if imu_bad.any():
        idx = np.flatnonzero(imu_bad)
        findings.append(
            QCFinding(
                kind=FindingKind.NAN_VALUE,
                severity="warning",
                message=f"{len(idx)} IMU samples hold NaN/inf (kept as they are)",
                count=len(idx),
                sample_range=(int(idx[0]), int(idx[-1]) + 1),
            )
        )
    lost = ~np.isfinite(arrays["opt_quat"]).all(axis=1)
    if lost.any():
        findings.append(
            QCFinding(
                kind=FindingKind.TRUTH_MISSING,
                severity="info",
                message=f"optical tracking lost in {int(lost.sum())} samples "
                f"({100 * lost.mean():.2f} %): truth is NaN there",
                count=int(lost.sum()),
            )
        )

    time_ns = np.rint(np.arange(n) * (NS_PER_S / rate)).astype(np.int64)
    imu_line = next(
        (ln.split(":", 1)[1].strip() for ln in str(description).splitlines() if ln.startswith("IMU:")), ""
    )
    info = SessionInfo(
        session=path.stem,
        activity=_activity(str(description)),
        device=imu_line,
        source_name=name,
        source_sha256=file_sha256(path),
        source_format="broad",
        nominal_rate_hz=rate,
        measured_rate_hz=float(NS_PER_S / np.median(np.diff(time_ns))),
        mag_rate_hz=rate,
        extra={"dataset": "BROAD (Laidig et al. 2021, CC BY 4.0)"},
    )
    truth = Truth(quat=arrays["opt_quat"], movement=movement, source="optical")
    return Recording(
        time_ns=time_ns,
        acc=arrays["imu_acc"],
        gyr=arrays["imu_gyr"],
        mag=arrays["imu_mag"],
        info=info,
        qc=QCReport(rows_read=n, rows_kept=n, findings=tuple(findings)),
        truth=truth,
    )


def _activity(description: str) -> str:
    """The one-line trial description of BROAD's ``info`` attribute (the line after ``Trial: ...``)."""
    lines = [ln.strip() for ln in description.splitlines()]
    for i, ln in enumerate(lines):
        if ln.startswith("Trial:") and i + 1 < len(lines):
            return lines[i + 1]
    return ""
