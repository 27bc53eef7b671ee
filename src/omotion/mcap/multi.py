"""Multi-sensor sessions: several sensors of one session in one MCAP file.

Layout
------
Each sensor's topics are today's one-sensor topics under its namespace (``/thigh/imu/data_raw``,
``/thigh/imu/mag``, ``/thigh/orientation/<filter>``, ...; same schemas, same encodings), and its
metadata records are named ``<record>/<sensor>`` (``omotion.session/thigh``, ``omotion.qc/thigh``,
``omotion.truth/thigh``, ``omotion.calibration/thigh`` with the attachment ``calibration.thigh.json``).
The file-level records are ``omotion.sensors`` (the session name, its sensors in order, the clock
alignment of :mod:`omotion.ingest.align`) and ``omotion.provenance``. A file without
``omotion.sensors`` is a one-sensor session, written and read exactly as before
(:func:`~omotion.mcap.write_session`, :func:`~omotion.mcap.read_session`), which refuse a
multi-sensor file rather than take one of its sensors.

All schemas, channels and metadata come before the data (as in a one-sensor file); then each
sensor's chunks, sensor after sensor (chunks of different channels overlap in time, as they already
do in a one-sensor file). Sample times are on the reference sensor's clock (the alignment's shifts
applied); each sensor keeps its own sample times.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..errors import McapFormatError
from ..records import Calibration, Orientation, Recording, SessionInfo
from ._topics import META_SENSORS, check_sensor_name, extra_columns, sensor_meta_name
from .reader import FusedSession, build_fused, load_channels
from .schemas import (
    FRAME_ID,
    META_CALIBRATION,
    META_PROVENANCE,
    META_QC,
    META_SESSION,
    META_TRUTH,
    encode_meta,
)
from .session import SessionWriter, add_schemas, check_times
from .writer import McapWriter

__all__ = ["MultiSession", "write_multi_session", "read_multi_session", "sensor_names"]


@dataclass(frozen=True)
class MultiSession:
    """What a multi-sensor MCAP holds.

    Attributes
    ----------
    session : str
        The session's name.
    sensors : dict
        Sensor name → :class:`~omotion.mcap.FusedSession` (its recording; its calibration and
        orientations when the file is a fused one), in session order.
    alignment : dict
        The clock alignment as written (:meth:`omotion.ingest.align.ClockAlignment.to_dict`; see
        :attr:`clock`), ``{}`` when none was recorded.
    provenance : dict
        ``omotion.provenance``.
    """

    session: str
    sensors: dict[str, FusedSession]
    alignment: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        """The sensor names, in session order."""
        return tuple(self.sensors)

    def _get(self, name: str) -> FusedSession:
        try:
            return self.sensors[name]
        except KeyError:
            raise McapFormatError(
                "no such sensor in the session",
                where=self.session,
                expected=" | ".join(self.names),
                found=repr(name),
            ) from None

    def recording(self, name: str) -> Recording:
        """The named sensor's :class:`~omotion.records.Recording`."""
        return self._get(name).recording

    def calibration(self, name: str) -> Calibration | None:
        """The named sensor's calibration (None in a session file, or when it had none)."""
        return self._get(name).calibration

    def orientation(self, name: str, filter: str | None = None) -> Orientation:
        """The named sensor's :class:`~omotion.records.Orientation` of ``filter`` (default: the first
        written, the main filter of ``omotion fuse`` / ``run``).
        """
        fs = self._get(name)
        if not fs.orientations:
            raise McapFormatError(
                "the sensor has no orientation (a session file, not a fused one: run omotion fuse)",
                where=f"{self.session} sensor {name}",
            )
        key = filter if filter is not None else next(iter(fs.orientations))
        if key not in fs.orientations:
            raise McapFormatError(
                "no orientation of this filter",
                where=f"{self.session} sensor {name}",
                expected=" | ".join(fs.orientations),
                found=repr(filter),
            )
        return fs.orientations[key]

    @property
    def clock(self):  # -> omotion.ingest.align.ClockAlignment | None
        """The alignment as a :class:`~omotion.ingest.align.ClockAlignment` (None when not recorded)."""
        if not self.alignment:
            return None
        from ..ingest.align import ClockAlignment

        return ClockAlignment.from_dict(self.alignment)


# ------------------------------------------------------------------------------------------------
# Writing
# ------------------------------------------------------------------------------------------------


class _SensorPart(SessionWriter):
    """One sensor's topics in a file written by :class:`_MultiWriter` (shares its McapWriter)."""

    def __init__(
        self,
        w: McapWriter,
        name: str,
        where: str,
        rec: Recording,
        calibration: Calibration | None,
        orientations: Sequence[Orientation],
    ) -> None:
        self._w = w
        self._ns = name
        self._where = f"{where} sensor {name}"
        t = check_times(rec.time_ns, self._where)
        columns = extra_columns(rec.extra, len(t), self._where) if rec.extra else []
        self._init_sensor(
            rec.info, calibration, orientations, rec.mag is not None, columns, rec.truth is not None, FRAME_ID
        )
        self._rec = rec
        self.set_qc(rec.qc)
        self._note_truth(rec)

    def _start(self, first: Any, *, complete: bool) -> None:  # pragma: no cover - started by the file
        raise McapFormatError("a sensor part is started by its file", where=self._where)


class _MultiWriter(SessionWriter):
    """The file (SessionWriter's partial file, fsync and rename) holding one part per sensor."""

    def __init__(
        self, path: Any, parts: Mapping[str, tuple], sensors_meta: dict[str, Any], **kw: Any
    ) -> None:
        super().__init__(path, SessionInfo(session=str(sensors_meta["session"])), with_mag=False, **kw)
        self._sensors_meta = sensors_meta
        try:
            self._parts = [_SensorPart(self._w, name, str(self.path), *spec) for name, spec in parts.items()]
        except BaseException:
            self.abort()  # nothing written yet: the partial file goes
            raise

    def write_all(self) -> None:
        self._start(None, complete=True)
        for part in self._parts:
            part.append(part._rec, last=True)

    def _start(self, first: Any, *, complete: bool) -> None:
        w = self._w
        w.start()
        sids = add_schemas(w, set().union(*(p._schemas_needed() for p in self._parts)))
        for p in self._parts:
            p._start_sensor(sids, p._samples_of(p._rec, p._where), complete=True)
            p._set_block()
        w.add_metadata(META_SENSORS, encode_meta(self._sensors_meta))
        w.add_metadata(META_PROVENANCE, encode_meta(self._provenance))
        self._started = True

    def _finish_sensor(self) -> None:
        for p in self._parts:
            p._finish_sensor()


def write_multi_session(
    recordings: Mapping[str, Recording],
    path: str | os.PathLike[str],
    *,
    session: str,
    alignment: Mapping[str, Any] | None = None,
    calibrations: Mapping[str, Calibration | None] | None = None,
    orientations: Mapping[str, Sequence[Orientation]] | None = None,
    provenance: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    compression: str = "zstd",
) -> os.PathLike[str]:
    """Write the sensors of one session into one MCAP (the layout of this module).

    Parameters
    ----------
    recordings
        Sensor name (a plain identifier, :func:`~omotion.mcap._topics.check_sensor_name`) → its
        Recording on the session's clock, in session order; two or more.
    path
        The ``*.mcap`` file.
    session
        The session's name.
    alignment
        The clock alignment (:meth:`~omotion.ingest.align.ClockAlignment.to_dict`), kept in
        ``omotion.sensors``.
    calibrations, orientations
        Per sensor, as :func:`~omotion.mcap.write_session` takes them (a fused file).
    provenance, overwrite, compression
        As for :func:`~omotion.mcap.write_session`.

    Returns
    -------
    Path
        The file written (as ``<name>.partial`` until complete, then renamed).
    """
    where = str(path)
    if len(recordings) < 2:
        raise McapFormatError(
            "a multi-sensor session needs two or more sensors (one sensor: write_session)",
            where=where,
            expected="≥ 2 sensors",
            found=str(len(recordings)),
        )
    seen: dict[str, str] = {}
    for name in recordings:
        check_sensor_name(name, where)
        if name.lower() in seen:
            raise McapFormatError(
                "two sensors differ only in letter case (their file names would collide)",
                where=where,
                found=f"{seen[name.lower()]!r} and {name!r}",
            )
        seen[name.lower()] = name
    calibrations = dict(calibrations or {})
    orientations = dict(orientations or {})
    for label, d in (("calibrations", calibrations), ("orientations", orientations)):
        unknown = sorted(set(d) - set(recordings))
        if unknown:
            raise McapFormatError(
                f"{label} of sensors not in the session",
                where=where,
                expected=" | ".join(recordings),
                found=str(unknown),
            )
    parts = {n: (rec, calibrations.get(n), list(orientations.get(n, ()))) for n, rec in recordings.items()}
    meta = {"session": session, "sensors": list(recordings), "alignment": dict(alignment or {})}
    with _MultiWriter(
        path, parts, meta, provenance=provenance, overwrite=overwrite, compression=compression
    ) as w:
        w.write_all()
    return w.path


# ------------------------------------------------------------------------------------------------
# Reading
# ------------------------------------------------------------------------------------------------


def sensor_names(path: str | os.PathLike[str]) -> tuple[str, ...]:
    """The sensors of a multi-sensor MCAP in session order; ``()`` for a one-sensor session, and for a
    file whose metadata cannot be read (the readers then say what is wrong with it).

    Reads the metadata records only (through the summary's index, no CRC check: cheap on long files).
    """
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    from ._format import open_mcap
    from .schemas import decode_meta

    try:
        with open_mcap(path) as f:
            reader = make_reader(f)
            for m in reader.iter_metadata():
                if m.name == META_SENSORS:
                    meta = decode_meta(dict(m.metadata))
                    return tuple(str(n) for n in meta.get("sensors", []))
    except (McapError, McapFormatError, struct.error, ValueError, EOFError, OSError):
        return ()
    return ()


def read_multi_session(path: str | os.PathLike[str], *, reader: str = "auto") -> MultiSession:
    """Read a multi-sensor session or fused MCAP: every sensor's recording (and calibration and
    orientations in a fused file), the clock alignment and the provenance.

    Raises
    ------
    McapFormatError
        A one-sensor file (read it with :func:`~omotion.mcap.read_session` / ``read_fused``), a sensor
        listed without its IMU topic, or the reader's own errors.
    """
    where = str(path)
    by_topic, meta, _ = load_channels(path, reader)
    info = meta.get(META_SENSORS)
    if info is None:
        raise McapFormatError(
            "not a multi-sensor session (no omotion.sensors record): read it with omotion.mcap.read_session "
            "or read_fused",
            where=where,
            expected="a multi-sensor session MCAP",
            found="a one-sensor session",
        )
    names = [str(n) for n in info.get("sensors", [])]
    sensors: dict[str, FusedSession] = {}
    for name in names:
        check_sensor_name(name, where)
        prefix = f"/{name}/"
        sub = {t[len(prefix) - 1 :]: cd for t, cd in by_topic.items() if t.startswith(prefix)}
        sub_meta = {
            base: meta[sensor_meta_name(name, base)]
            for base in (META_SESSION, META_QC, META_TRUTH, META_CALIBRATION)
            if sensor_meta_name(name, base) in meta
        }
        if META_PROVENANCE in meta:
            sub_meta[META_PROVENANCE] = meta[META_PROVENANCE]
        sensors[name] = build_fused(sub, sub_meta, f"{where} sensor {name}")
    return MultiSession(
        session=str(info.get("session", "")),
        sensors=sensors,
        alignment=dict(info.get("alignment") or {}),
        provenance=meta.get(META_PROVENANCE, {}),
    )
