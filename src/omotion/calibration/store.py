"""The device calibration store: passing calibrations filed under the device serial, reused for sessions
that cannot be calibrated on their own.

Layout: ``<root>/<serial>/<id>.json``, one ``calibration.json`` per calibration (readable by
:func:`omotion.calibration.load_calibration` and ``omotion fuse --calibration``), never overwritten:
``id`` is the session's start time (UTC, the recording's clock) and the first 12 hex digits of the
sha256 of the record, so filing the same calibration twice finds it already there. Files are written
atomically (:func:`omotion._io.atomic_write`).

The root is ``--store DIR``, else ``$OMOTION_CALIBRATION_STORE``, else
``~/.local/share/omotion/calibrations`` (:func:`store_root`).

A session uses the latest passing calibration of its serial from *before* it (:func:`usable_for`:
a calibration holds for a device until the device changes; never the session's own), and only after
:func:`check_stored`: applied to the session, the field norm must stay near the stored field strength
and constant, and the dip near the stored dip
(:class:`~omotion.calibration.params.StoreParams`); a device that was dropped or got a magnet glued on
fails it, with the numbers.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_write
from .._spill import release_rows
from ..conventions import STANDARD_GRAVITY
from ..errors import CalibrationError
from ..records import Calibration, Recording
from .blocks import applied, finite_rows, spans
from .metrics import dip_angles_deg, norm3
from .params import CalibrationParams

ENV_VAR = "OMOTION_CALIBRATION_STORE"
_SERIAL_OK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


def store_root(path: str | os.PathLike[str] | None = None) -> Path:
    """The store folder: ``path``, else ``$OMOTION_CALIBRATION_STORE``, else
    ``~/.local/share/omotion/calibrations``.
    """
    if path is not None:
        return Path(path)
    env = os.environ.get(ENV_VAR, "").strip()
    if env:
        return Path(env)
    return Path.home() / ".local" / "share" / "omotion" / "calibrations"


def _serial_dir(root: Path, serial: str) -> Path:
    s = str(serial or "").strip()
    if not _SERIAL_OK.match(s):
        raise CalibrationError(
            "device serial unusable for the calibration store",
            expected="letters, digits, '.', '_' or '-' (1-64 characters)",
            found=repr(s),
        )
    return root / s


@dataclass(frozen=True)
class StoredCalibration:
    """One entry of the store: its id, file, the record, and when its session started (UTC ISO)."""

    id: str
    path: Path
    calibration: Calibration
    start_time_utc: str

    def summary(self) -> dict[str, Any]:
        c = self.calibration
        m = c.mag
        return {
            "id": self.id,
            "path": str(self.path),
            "session": c.source.get("session", ""),
            "start_time_utc": self.start_time_utc,
            "verdict": c.gate.verdict,
            "method": m.method if m else "none",
            "field_ut": float(m.field_ut) if m else None,
            "dip_deg": m.metrics.dip_deg if m else None,
            "chosen": (c.mag_choice or {}).get("chosen", "fitted"),
        }


def _start_utc(cal: Calibration) -> str:
    return _utc_text((cal.source or {}).get("start_time", ""))


def file_calibration(cal: Calibration, root: str | os.PathLike[str] | None = None) -> StoredCalibration:
    """File a passing calibration under its device serial; return the entry (the existing one when the
    same record is already filed).

    Raises
    ------
    CalibrationError
        The calibration did not pass its gate, has no magnetometer model, or names no device serial.
    """
    serial = (cal.device or {}).get("serial", "")
    if cal.gate.verdict != "pass":
        raise CalibrationError(
            "only a passing calibration is filed in the store",
            expected="gate verdict pass",
            found=cal.gate.verdict,
        )
    if cal.mag is None:
        raise CalibrationError("a calibration without a magnetometer model is not filed", found="mag: none")
    if not serial:
        raise CalibrationError(
            "the session names no device serial: the calibration cannot be filed",
            where=(cal.source or {}).get("session", ""),
            expected="info.serial",
            found="empty",
        )
    d = _serial_dir(store_root(root), serial)
    text = cal.to_json() + "\n"
    start = _start_utc(cal)
    stamp = start.replace("-", "").replace(":", "") if start else "undated"
    ident = f"{stamp}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"
    path = d / f"{ident}.json"
    if not path.exists():
        d.mkdir(parents=True, exist_ok=True)
        with atomic_write(path, "w", encoding="utf-8") as fh:
            fh.write(text)
    return StoredCalibration(id=ident, path=path, calibration=cal, start_time_utc=start)


def list_calibrations(serial: str, root: str | os.PathLike[str] | None = None) -> list[StoredCalibration]:
    """The filed calibrations of ``serial``, oldest first (by their session's start time, then id).

    A file that does not parse as a calibration, or names another serial, is skipped (never mixed in).
    """
    from .io import load_calibration

    d = _serial_dir(store_root(root), serial)
    out = []
    for p in sorted(d.glob("*.json")) if d.is_dir() else []:
        try:
            cal = load_calibration(p)
        except CalibrationError:
            continue
        if str((cal.device or {}).get("serial", "")) != serial:
            continue
        out.append(StoredCalibration(id=p.stem, path=p, calibration=cal, start_time_utc=_start_utc(cal)))
    return sorted(out, key=lambda e: (e.start_time_utc, e.id))


def latest_passing(serial: str, root: str | os.PathLike[str] | None = None) -> StoredCalibration | None:
    """The latest filed calibration of ``serial`` whose gate passed, or None."""
    ok = [
        e
        for e in list_calibrations(serial, root)
        if e.calibration.gate.verdict == "pass" and e.calibration.mag is not None
    ]
    return ok[-1] if ok else None


def _utc_text(start_time: str) -> str:
    """A session's start time as the store's UTC text (``%Y-%m-%dT%H:%M:%SZ``), "" when absent or
    unreadable (an undated session).
    """
    if start_time:
        try:
            return datetime.fromisoformat(start_time).astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
        except ValueError:
            pass
    return ""


def usable_for(
    serial: str,
    start_time: str,
    source_sha256: str = "",
    root: str | os.PathLike[str] | None = None,
) -> StoredCalibration | None:
    """The stored calibration a session of ``serial`` that started at ``start_time`` uses: the latest
    passing one whose session started **before** it, never one made from the session itself.

    A calibration is valid for a device from when it was made until the device changes (a drop, a
    magnet glued on: :func:`check_stored` refuses it then), so a session takes the device's state as
    last calibrated before it, not one measured later. One from the same second counts as before
    when it was made from another recording (a device whose clock was not set, the simulator's
    default start time): there is no telling which came first, and refusing it would refuse the
    only calibration such a device has. This also makes it independent of the order in
    which a study's sessions run and of calibrations filed afterwards: rerunning an old session
    gives what it gave (:func:`omotion.batch.run_study` runs the sessions of one device in start
    order, so every earlier calibration is filed before a later session looks).

    Parameters
    ----------
    serial : str
        The device serial (a serial unusable for the store: None).
    start_time : str
        The session's start time (ISO 8601, any offset). Empty (an undated session): the latest
        passing calibration of the device not made from it, dated or not, since the session cannot
        be placed in its history; an undated calibration is never used for a dated session (it may
        be later).
    source_sha256 : str
        The session's source sha256: a calibration made from it (an earlier run of the same session)
        is skipped, so a session's result never depends on its own previous run. Empty (unknown): a
        calibration of the same start time is not taken.
    """
    serial = str(serial or "").strip()
    if not serial or not _SERIAL_OK.match(serial):
        return None
    start = _utc_text(start_time)
    ok = [
        e
        for e in list_calibrations(serial, root)
        if e.calibration.gate.verdict == "pass"
        and e.calibration.mag is not None
        and _before(e, start, source_sha256)
    ]
    return ok[-1] if ok else None


def _before(e: StoredCalibration, start: str, source_sha256: str) -> bool:
    """Whether ``e`` is a calibration from before a session starting at ``start`` (UTC text) with that
    source sha256: made earlier, or at the same second from another recording (a device whose clock
    was not set, or a simulator's default start), never from the session itself.
    """
    other = bool(source_sha256) and (e.calibration.source or {}).get("sha256") != source_sha256
    if not start:
        return not source_sha256 or other
    return bool(e.start_time_utc) and (e.start_time_utc < start or (e.start_time_utc == start and other))


def entry_ref(entry: StoredCalibration | None) -> dict[str, str] | None:
    """What identifies a stored calibration for a rerun decision: its id and the sha256 of its file
    (an entry edited in place has the same id and another sha256). None for no entry (or a file that
    has gone).
    """
    if entry is None:
        return None
    try:
        sha = hashlib.sha256(entry.path.read_bytes()).hexdigest()
    except OSError:
        return None
    return {"id": entry.id, "sha256": sha}


def get_calibration(serial: str, ident: str, root: str | os.PathLike[str] | None = None) -> StoredCalibration:
    """One entry by id (or ``latest``)."""
    entries = list_calibrations(serial, root)
    if ident == "latest":
        e = latest_passing(serial, root)
        if e is not None:
            return e
    for e in entries:
        if e.id == ident:
            return e
    raise CalibrationError(
        "no such stored calibration",
        where=str(store_root(root) / serial),
        expected="an id of `omotion calibrations list " + serial + "`",
        found=repr(ident),
    )


@dataclass(frozen=True)
class StoredCheck:
    """How well a stored calibration fits a session (its model applied to the session's field)."""

    fits: bool
    reason: str
    field_dev_pct: float
    norm_std_pct: float
    dip_dev_deg: float | None
    samples: int

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in dataclasses.asdict(self).items()}


def check_stored(
    recording: Recording, stored: Calibration, params: CalibrationParams | None = None
) -> StoredCheck:
    """Check a stored calibration against ``recording``: field norm (mean vs the stored B, and its std)
    and dip (mean at low-motion samples vs the stored dip), with :class:`StoreParams` limits.
    """
    p = (params or CalibrationParams()).store
    pm = (params or CalibrationParams()).mag
    if stored.mag is None:
        return StoredCheck(
            False, "the stored calibration has no magnetometer model", float("nan"), float("nan"), None, 0
        )
    # block by block, each block's pages released behind it (a day-long session: omotion.runinput)
    ok = np.zeros(len(recording), dtype=bool) if recording.mag is None else finite_rows(recording.mag)
    if ok.sum() < 10:
        return StoredCheck(
            False,
            "the session has no magnetometer samples to check it on",
            float("nan"),
            float("nan"),
            None,
            int(ok.sum()),
        )
    b = float(stored.mag.field_ut)
    # the field norm of the finite samples under the stored model, and the dip of the still ones among
    # them (row by row: the same values per block as over the whole selection)
    # the dips fill a prefix of a (K,) array (pages untouched are never resident): its mean is the
    # same pairwise sum as of the blocks' dips concatenated, with no list of blocks and no copy
    n, dips = np.empty(int(ok.sum())), np.empty(int(ok.sum()))
    k = kd = 0
    for lo, hi in spans(len(recording)):
        sel = ok[lo:hi]
        if sel.any():
            M = applied(stored.mag, np.asarray(recording.mag[lo:hi], dtype=float)[sel])
            acc = np.asarray(recording.acc[lo:hi], dtype=float)[sel]
            gyr = np.asarray(recording.gyr[lo:hi], dtype=float)[sel]
            n[k : k + len(M)] = norm3(M)
            k += len(M)
            still = (np.abs(norm3(acc) - STANDARD_GRAVITY) < pm.dip_acc_tol_m_s2) & (
                norm3(gyr) < pm.dip_max_gyr_rad_s
            )
            d = dip_angles_deg(M[still], acc[still])
            dips[kd : kd + len(d)] = d
            kd += len(d)
        release_rows(recording.mag, lo, hi)
        release_rows(recording.acc, lo, hi)
        release_rows(recording.gyr, lo, hi)
    ref_dip = stored.mag.metrics.dip_deg
    dip_dev = None
    if ref_dip is not None and kd >= 10:
        dip_dev = float(np.mean(dips[:kd]) - float(ref_dip))
    del dips
    std = float(100.0 * n.std() / b)
    median = float(np.median(n, overwrite_input=True))  # after the std: in place, the same order statistics
    del n
    dev = float(100.0 * (median - b) / b)
    bad = []
    if abs(dev) > p.max_field_dev_pct:
        bad.append(
            f"field norm {median:.1f} µT is {dev:+.1f} % from the stored {b:.1f} µT (limit "
            f"{p.max_field_dev_pct:g} %)"
        )
    if std > p.max_norm_std_pct:
        bad.append(f"field-norm std {std:.1f} % of B (limit {p.max_norm_std_pct:g} %)")
    if dip_dev is not None and abs(dip_dev) > p.max_dip_dev_deg:
        bad.append(
            f"dip {float(ref_dip) + dip_dev:.1f}° is {dip_dev:+.1f}° from the stored {float(ref_dip):.1f}° "
            f"(limit {p.max_dip_dev_deg:g}°)"
        )
    nums = f"norm {dev:+.1f} % from B, std {std:.1f} %" + (
        f", dip {dip_dev:+.1f}°" if dip_dev is not None else ", dip not checked (no low-motion samples)"
    )
    if bad:
        return StoredCheck(
            False,
            "it no longer fits this session (dropped, a magnet near it, or another "
            "place?): " + "; ".join(bad),
            dev,
            std,
            dip_dev,
            int(ok.sum()),
        )
    return StoredCheck(True, f"it fits this session ({nums})", dev, std, dip_dev, int(ok.sum()))


#: ``entry`` of :func:`calibrate_with_store` not given: it selects one itself (:func:`usable_for`).
SELECT = object()


def calibrate_with_store(
    recording: Recording,
    *,
    root: str | os.PathLike[str] | None = None,
    file: bool = True,
    entry: Any = SELECT,
    **kwargs: Any,
) -> tuple[Calibration, StoredCalibration | None]:
    """:func:`omotion.calibration.calibrate` with the device's stored calibration as the incumbent and
    fallback (the latest passing one from before this session: :func:`usable_for`), then (``file``)
    the result filed when it passed and was made from this session (a fitted or identity model, not
    the stored one reused).

    ``entry``: the stored calibration to use (None: none), when the caller selected it already (a
    batch records the one it selected in the rerun key); by default :func:`usable_for` selects it.

    Returns the calibration and the entry filed (None when nothing was filed). A session without a
    serial is calibrated on its own and not filed.
    """
    from .core import calibrate

    serial = str(recording.info.serial or "").strip()
    if entry is SELECT:
        entry = select_for(recording, root)
    ref = entry_ref(entry)
    info = (
        None
        if entry is None
        else {
            "id": entry.id,
            "path": str(entry.path),
            "session": entry.calibration.source.get("session", ""),
            "start_time_utc": entry.start_time_utc,
            **({"sha256": ref["sha256"]} if ref else {}),
        }
    )
    cal = calibrate(
        recording, stored=None if entry is None else entry.calibration, stored_info=info, **kwargs
    )
    filed = None
    if (
        file
        and serial
        and _SERIAL_OK.match(serial)
        and cal.gate.verdict == "pass"
        and cal.mag_choice.get("chosen") != "stored"
    ):
        filed = file_calibration(cal, root)
    return cal, filed


def select_for(recording: Recording, root: str | os.PathLike[str] | None = None) -> StoredCalibration | None:
    """:func:`usable_for` the session ``recording`` (its serial, start time and source sha256)."""
    info = recording.info
    return usable_for(info.serial, info.start_time, info.source_sha256, root)
