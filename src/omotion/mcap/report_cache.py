"""Report data written at fuse time: a fused file's session report without reading its samples.

A fused file by reference (``omotion fuse`` / ``run`` without ``--standalone``) gets one metadata
record :data:`REPORT_CACHE` holding what ``omotion report`` of it computes from the samples, computed
once at fuse time from the estimates *as the file holds them*
(:func:`~omotion.mcap.as_read.orientation_as_read`, :func:`~omotion.mcap.as_read.mag_as_read`), with the
report's own code:

* the computed parts of the analysis (:func:`omotion.reports.analysis_types.computed_to_dict`: range
  of motion, repetitions, errors against truth, Table I, between-filter differences, quality flags),
* the figures' series reduced to what is drawn (:func:`omotion.reports.reduced.reduce`: pixel-column
  envelopes, the drawn cloud subsample; ~0.5 MB whatever the session's length).

So a report from it has the numbers and figures of a report from the samples, bit for bit (tested).
It is used only when valid (:func:`load`): its format version and the omotion version that wrote it
are this one's, the analysis parameters are the ones in force, and the file is the one it was made
for (the referenced session's sha256, sample count and times; every filter with its message count, in
order; the QC and calibration records). Otherwise, and for files without it (older files,
``--standalone``, multi-sensor), the report reads the samples as before. The record is covered by the
file's data-section CRC, which every read checks.
"""

from __future__ import annotations

import base64
import dataclasses
import hashlib
import io
import logging
import os
import zlib
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .. import __version__
from ..errors import ReportError
from ..records import Calibration, Orientation, Recording

__all__ = [
    "REPORT_CACHE",
    "CACHE_VERSION",
    "MainFilterNotInFile",
    "ReportCache",
    "ReportData",
    "build",
    "encode",
    "load",
    "session_report",
]

log = logging.getLogger("omotion.mcap")
#: The report's log (`omotion report -v` says which path it took and why).
report_log = logging.getLogger("omotion.report")

#: The metadata record's name.
REPORT_CACHE = "omotion.report_cache"
#: Its format; a record of another version is not used (the report reads the samples).
CACHE_VERSION = 1
_ENCODING = "npz+zlib+base64"


@dataclass(frozen=True)
class ReportCache:
    """A decoded :data:`REPORT_CACHE` record.

    ``header``: version, omotion version, analysis parameters, ``made_from`` (the fingerprint
    :func:`load` checks), ``computed`` (the analysis parts), ``has_sigma``, ``truth_source``, the
    figure layout (which series are present); ``arrays``: the reduced figure series by name.
    """

    header: dict[str, Any]
    arrays: dict[str, np.ndarray]

    @property
    def main_filter(self) -> str:
        return str(self.header["computed"]["main_filter"])

    @property
    def filters(self) -> list[str]:
        return [str(n) for n, _ in self.header["made_from"]["filters"]]


def _digest(d: Mapping[str, Any] | None) -> str:
    """sha256 of a metadata record as a reader decodes it (the same for the record before writing and
    the record read back).
    """
    from .schemas import decode_meta, dumps, encode_meta

    norm = decode_meta(encode_meta(dict(d or {})))
    return hashlib.sha256(dumps(norm).encode("utf-8")).hexdigest()


def fingerprint(
    *,
    source: Mapping[str, Any] | None,
    filters: list[tuple[str, int]],
    qc: Mapping[str, Any] | None,
    calibration: Mapping[str, Any] | None,
    session: Mapping[str, Any] | None,
    provenance: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """What a cache was made from and the records a report from it shows: the referenced session
    (sha256, samples, first/last time), the filters in file order with their message counts, digests
    of the QC, calibration, session and provenance records as a reader decodes them (so a report from
    the cache needs no data-section CRC pass: every record it uses is checked here or by the cache's
    own sha256).
    """
    src = None
    if source is not None:
        src = {k: source.get(k) for k in ("sha256", "samples", "first_time_ns", "last_time_ns")}
    return {
        "source": src,
        "filters": [[str(n), int(k)] for n, k in filters],
        "qc_sha256": _digest(qc),
        "calibration_sha256": _digest(calibration),
        "session_sha256": _digest(session),
        "provenance_sha256": _digest(provenance),
    }


def build(
    recording: Recording,
    orientations: Mapping[str, Orientation],
    calibration: Calibration | None,
    *,
    source: Mapping[str, Any] | None,
    session: Mapping[str, Any] | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> dict[str, str]:
    """The :data:`REPORT_CACHE` metadata of a fused file (for ``SessionWriter.add_metadata``).

    ``recording``: the session's samples (its raw field is drawn as read back,
    :func:`~omotion.mcap.as_read.mag_as_read`, on the drawn rows); ``orientations``: every filter as
    the file holds it (:func:`~omotion.mcap.as_read.orientation_as_read`), in the order written;
    ``source``, ``session``, ``provenance``: the ``omotion.source_session``, ``omotion.session`` and
    ``omotion.provenance`` records the file holds (their digests go into the fingerprint).
    :class:`ReportData` given the filters one at a time (what ``fuse_to_file`` does as it writes
    them, holding only the main filter's record and the one just written).
    """
    data = ReportData(recording, calibration)
    for name, o in orientations.items():
        data.add(name, o)
    return data.record(source=source, session=session, provenance=provenance)


class ReportData:
    """The :data:`REPORT_CACHE` record of a fused file, built one filter at a time as the filters are
    written (main filter first): :meth:`add` computes at once what that filter's estimate gives
    (its part of the analysis, :func:`~omotion.reports.analysis.filter_result`; the main filter's
    own, :func:`~omotion.reports.analysis.main_result`; its reduced figure series), after which the
    caller may drop the estimate; of the main filter only the quaternion and angles are kept, and
    only without truth (the other filters' differences to it). :meth:`record` puts the parts
    together (:func:`~omotion.reports.analysis.assemble_analysis`): the bytes :func:`build` of every
    filter at once gives (by construction: one code; tested against the report from the samples).

    ``recording``: the session's samples as fused; ``calibration``: the one applied.
    """

    def __init__(self, recording: Recording, calibration: Calibration | None) -> None:
        from ..reports.analysis_types import load_analysis_params

        self.recording, self.calibration = recording, calibration
        self.params = load_analysis_params()
        self.truth: Any = None
        self.main: tuple[str, Orientation] | None = None
        self.mine: Any = None
        self.results: list[Any] = []
        self.filters: list[tuple[str, int]] = []
        self.figures: dict[str, Any] = {}
        self.comparison: dict[str, np.ndarray] = {}
        self.errors: dict[str, dict[str, np.ndarray]] = {}
        self.t_comparison = self.t_errors = None
        self.times: Any = None
        self.heading_available = self.has_sigma = False
        self.failed: Exception | None = None

    def add(self, name: str, o: Orientation) -> None:
        """Filter ``name``'s estimate as the file holds it (the first call: the main filter). An
        analysis error (an :class:`~omotion.errors.OmotionError`) is kept: :meth:`record` then
        gives None and the file has no report data, as before.
        """
        import gc

        from ..errors import OmotionError

        if self.failed is not None:
            return
        # the filter's stage's reference cycles collected before this part's temporaries (one day's
        # run entered the last filter's part with ~0.5 GB more held, freed only later; not seen
        # with this collection: docs/decisions.md "The report side in bounded memory")
        gc.collect()
        try:
            self._add(name, o)
        except OmotionError as exc:
            self.failed = exc

    def _add(self, name: str, o: Orientation) -> None:
        from .._memory import trim
        from ..reports import figures as F
        from ..reports.accuracy import error_series
        from ..reports.analysis import check_length, filter_result, main_result, truth_context
        from ..reports.motion import axis_angle_deg
        from ..reports.reduced import (
            TimeBase,
            flag_masks,
            reduce_comparison,
            reduce_errors,
            reduce_orientation,
            reduce_rom,
        )

        rec = self.recording
        check_length(name, o, len(rec))
        first = self.mine is None
        if first:
            self.truth = truth_context(rec, o.time_ns, params=self.params)
            # the figures' pixel columns on the session's times, made once (no (N,) time made)
            self.times = TimeBase(None, time_ns=rec.time_ns)
            trim()  # (the recording's times read: out of memory when spilled)
        truth, times = self.truth, self.times
        # this filter's error series against the truth: for its table and its envelope, then dropped
        series = error_series(o, truth.truth) if truth is not None else None
        if first:
            angles: dict[str, np.ndarray] = {}

            # the movement axis' angle: computed once, for the repetitions and the figure
            def angle(axis: str) -> np.ndarray:
                if axis not in angles:
                    angles[axis] = axis_angle_deg(o, axis)
                return angles[axis]

            self.mine = mine = main_result(rec, name, o, self.calibration, self.params, angle_deg=angle)
            rom: dict[str, Any] = {}
            if mine.rom and mine.repetitions is not None:  # its figure, then the angle is dropped
                a = angle(mine.repetitions.axis)
                peaks = None
                if mine.repetitions.count:  # (the times counted block by block: no (N,) time)
                    peaks = F.peak_angles(None, a, mine.repetitions, time_ns=rec.time_ns)
                rom = reduce_rom(times, a, peaks)
                del a
            del angles, angle
            euler_truth = truth.euler_deg if truth is not None else None
            self.figures = reduce_orientation(times, o.euler_deg, o.sigma_deg, euler_truth, flag_masks(o))
            self.figures.update(rom)
            self.heading_available = bool(o.heading_available)
            self.has_sigma = o.sigma_deg is not None
            if truth is None:  # the others' differences to it: its quaternion and angles only
                self.main = (name, dataclasses.replace(o, sigma_deg=None, flags={}))
        self.results.append(filter_result(name, o, truth, series=series, main=self.main))
        self.filters.append((name, len(o)))
        self.t_comparison, self.comparison[name] = reduce_comparison(times, o.euler_deg)
        if series is not None:
            self.t_errors, red = reduce_errors(times, [(name, series)])
            self.errors.update(red)
        del series
        trim()  # the pages of the records read (spilled, at rest) and of the recording leave memory

    def record(
        self,
        *,
        source: Mapping[str, Any] | None,
        session: Mapping[str, Any] | None = None,
        provenance: Mapping[str, Any] | None = None,
    ) -> dict[str, str]:
        """The :data:`REPORT_CACHE` metadata (as :func:`build`); the analysis error of an :meth:`add`
        is raised here.
        """
        from .._memory import trim
        from ..reports.analysis import assemble_analysis
        from ..reports.analysis_types import computed_to_dict
        from ..reports.reduced import FigureData, drawn_field, reduce_cloud, reduce_comparison
        from .as_read import mag_as_read

        if self.failed is not None:
            raise self.failed
        if self.mine is None:
            raise ReportError(
                "no filter given for the report data", expected="at least one filter", found="none"
            )
        rec, truth = self.recording, self.truth
        main = self.filters[0][0]
        a = assemble_analysis(rec, main, self.mine, self.results, truth, self.calibration)
        kw: dict[str, Any] = {}
        if len(self.filters) > 1:
            tc = None if truth is None else reduce_comparison(self.times, truth.euler_deg)[1]
            kw.update(t_comparison=self.t_comparison, eulers=dict(self.comparison), truth_comparison=tc)
        if a.errors and self.errors:
            kw.update(t_errors=self.t_errors, errors=dict(self.errors))
        field = drawn_field(rec)
        fd = FigureData(
            heading_available=self.heading_available,
            mag_raw=None
            if field is None
            else mag_as_read(reduce_cloud(field)),  # the drawn rows as read back
            **self.figures,
            **kw,
        )
        arrays, layout = _figure_arrays(fd)
        trim()  # the recording's pages read (the drawn field's rows) leave memory
        header = {
            "version": CACHE_VERSION,
            "omotion_version": __version__,
            "params": asdict(self.params),
            "made_from": fingerprint(
                source=source,
                filters=list(self.filters),
                qc=rec.qc.to_dict(),
                calibration=self.calibration.to_dict() if self.calibration is not None else None,
                session=session,
                provenance=provenance,
            ),
            "computed": computed_to_dict(a),
            "has_sigma": self.has_sigma,
            "truth_source": rec.truth.source if rec.truth is not None else None,
            "layout": layout,
        }
        return encode(header, arrays)


def add_report_cache(
    writer: Any,
    data: ReportData | None,
    session: str | os.PathLike[str] | None,
    fused: str | os.PathLike[str],
) -> None:
    """Add the :data:`REPORT_CACHE` record to an open fused file by reference (``writer``: its
    :class:`~omotion.mcap.SessionWriter`; ``data``: the :class:`ReportData` given every filter as the
    file holds it, in the order written; ``session``: the referenced session.mcap). Nothing is added
    without a session (a self-contained file is read whole by its report) or for a multi-sensor
    writer. A report that cannot be computed here (an analysis error) leaves the record out: the
    report of the file then says why, as before.
    """
    from ..errors import OmotionError

    # the records this writer writes (package-internal state: exactly what the file will hold)
    src, info, prov = (getattr(writer, k, None) for k in ("_source", "_info", "_provenance"))
    if session is None or data is None or not data.filters and data.failed is None:
        return
    if src is None or info is None or getattr(writer, "_ns", ""):
        return
    try:
        record = data.record(source=src.to_dict(), session=info.to_dict(), provenance=prov)
    except OmotionError as exc:
        log.info("%s: no report data written at fuse time (%s)", fused, exc)
        return
    writer.add_metadata(REPORT_CACHE, record)


def _figure_arrays(fd: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays of a reduced :class:`~omotion.reports.reduced.FigureData` by name, and what is
    present (names of the masks, filters and error series in order).
    """
    arr: dict[str, np.ndarray] = {"t_orientation": fd.t_orientation, "euler": fd.euler}
    if fd.band is not None:
        arr["band_lo"], arr["band_hi"] = fd.band
    if fd.truth is not None:
        arr["truth"] = fd.truth
    for k, m in fd.masks.items():
        arr[f"mask/{k}"] = np.asarray(m, dtype=bool)
    if fd.eulers is not None:
        arr["t_comparison"] = fd.t_comparison
        for k, v in fd.eulers.items():
            arr[f"euler/{k}"] = v
        if fd.truth_comparison is not None:
            arr["truth_comparison"] = fd.truth_comparison
    if fd.rom_angle is not None:
        arr["t_rom"], arr["rom_angle"] = fd.t_rom, fd.rom_angle
        if fd.peak_deg is not None:
            arr["peak_deg"] = fd.peak_deg
    if fd.errors is not None:
        arr["t_errors"] = fd.t_errors
        for k, v in fd.errors.items():
            for q, x in v.items():
                arr[f"error/{k}/{q}"] = x
    if fd.mag_raw is not None:
        arr["mag_raw"] = fd.mag_raw
    layout = {
        "heading_available": bool(fd.heading_available),
        "masks": list(fd.masks),
        "eulers": list(fd.eulers) if fd.eulers is not None else None,
        "errors": {k: list(v) for k, v in fd.errors.items()} if fd.errors is not None else None,
    }
    return {k: np.ascontiguousarray(v) for k, v in arr.items()}, layout


def figure_data_of(cache: ReportCache) -> Any:
    """The reduced :class:`~omotion.reports.reduced.FigureData` a cache holds."""
    from ..reports.reduced import FigureData

    a, lay = cache.arrays, cache.header["layout"]
    eulers = None if lay["eulers"] is None else {k: a[f"euler/{k}"] for k in lay["eulers"]}
    errors = None
    if lay["errors"] is not None:
        errors = {k: {q: a[f"error/{k}/{q}"] for q in qs} for k, qs in lay["errors"].items()}
    return FigureData(
        heading_available=bool(lay["heading_available"]),
        t_orientation=a["t_orientation"],
        euler=a["euler"],
        band=(a["band_lo"], a["band_hi"]) if "band_lo" in a else None,
        truth=a.get("truth"),
        masks={k: a[f"mask/{k}"] for k in lay["masks"]},
        t_comparison=a.get("t_comparison"),
        eulers=eulers,
        truth_comparison=a.get("truth_comparison"),
        t_rom=a.get("t_rom"),
        rom_angle=a.get("rom_angle"),
        peak_deg=a.get("peak_deg"),
        t_errors=a.get("t_errors"),
        errors=errors,
        mag_raw=a.get("mag_raw"),
    )


def encode(header: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> dict[str, str]:
    """The metadata map of a cache: an uncompressed ``.npz`` (the arrays and the header as JSON
    bytes), zlib-compressed, base64 text (never valid JSON, so readers keep it as a string).
    """
    from .schemas import dumps

    buf = io.BytesIO()
    head = np.frombuffer(dumps(dict(header)).encode("utf-8"), dtype=np.uint8)
    np.savez(buf, **{"__header__": head}, **{f"a:{k}": v for k, v in arrays.items()})
    data = base64.b64encode(zlib.compress(buf.getvalue(), 6)).decode("ascii")
    return {"encoding": _ENCODING, "sha256": hashlib.sha256(data.encode("ascii")).hexdigest(), "data": data}


def decode(record: Mapping[str, Any]) -> ReportCache:
    """The inverse of :func:`encode` (ValueError, KeyError, OSError ... on a malformed record)."""
    import json

    if record.get("encoding") != _ENCODING:
        raise ValueError(f"encoding {record.get('encoding')!r}")
    text = str(record["data"])
    if hashlib.sha256(text.encode("ascii")).hexdigest() != record.get("sha256"):
        raise ValueError("its sha256 does not match its data (damaged)")
    raw = zlib.decompress(base64.b64decode(str(record["data"]), validate=True))
    with np.load(io.BytesIO(raw), allow_pickle=False) as z:
        header = json.loads(bytes(z["__header__"]).decode("utf-8"))
        arrays = {k[2:]: z[k] for k in z.files if k.startswith("a:")}
    if not isinstance(header, dict):
        raise ValueError("header is not an object")
    return ReportCache(header, arrays)


def load(
    meta: Mapping[str, Mapping[str, Any]],
    summary: Any,
    where: str,
) -> tuple[ReportCache | None, str]:
    """The file's cache when present and valid for this file and this omotion, else None, with the
    reason it is not used (for the log).

    ``meta``: the file's decoded metadata records; ``summary``: its MCAP summary (the channels and
    their message counts).
    """
    from ..reports.analysis_types import load_analysis_params
    from .schemas import (
        META_CALIBRATION,
        META_PROVENANCE,
        META_QC,
        META_SESSION,
        META_SOURCE,
        ORIENTATION_PREFIX,
    )

    record = meta.get(REPORT_CACHE)
    if record is None:
        return None, "no report data written at fuse time"
    try:
        cache = decode(record)
        h = cache.header
        if h.get("version") != CACHE_VERSION:
            return None, f"report data version {h.get('version')!r}, this omotion reads {CACHE_VERSION}"
        if h.get("omotion_version") != __version__:
            return None, f"report data written by omotion {h.get('omotion_version')}, this is {__version__}"
        if h.get("params") != asdict(load_analysis_params()):
            return None, "report data made with other analysis parameters"
        counts = summary.statistics.channel_message_counts if summary.statistics is not None else {}
        filters = [
            (ch.topic[len(ORIENTATION_PREFIX) :], int(counts.get(cid, 0)))
            for cid, ch in sorted(summary.channels.items())
            if ch.topic.startswith(ORIENTATION_PREFIX) and "/" not in ch.topic[len(ORIENTATION_PREFIX) :]
        ]
        now = fingerprint(
            source=meta.get(META_SOURCE),
            filters=filters,
            qc=meta.get(META_QC),
            calibration=meta.get(META_CALIBRATION),
            session=meta.get(META_SESSION),
            provenance=meta.get(META_PROVENANCE),
        )
        if now != h.get("made_from"):
            differ = [k for k in now if now[k] != h.get("made_from", {}).get(k)]
            return None, f"report data made from another file ({', '.join(differ)} differ)"
        return cache, ""
    except Exception as exc:  # a malformed record is not used; the samples are read instead
        log.warning("%s: %s record not usable (%s): reading the samples", where, REPORT_CACHE, exc)
        return None, f"report data not readable ({exc})"


# --------------------------------------------------------------------------------------------------
# The report of a fused file: from its report data when valid, else from its samples (one owner of
# that choice: `omotion report` and `omotion run`)
# --------------------------------------------------------------------------------------------------


class MainFilterNotInFile(ReportError):
    """``main_filter`` names no filter of the fused file (``omotion report --main-filter``)."""


def session_report(
    fused: str | os.PathLike[str],
    *,
    main_filter: str | None = None,
    source_session: str | os.PathLike[str] | None = None,
    lang: str = "en",
    segment: Any = None,
    head: Any = None,
    provenance: Mapping[str, Any] | None = None,
    calibration_error: str = "",
    from_samples: Callable[[], Any] | None = None,
) -> Any:
    """The session :class:`~omotion.reports.html.Report` of a single-sensor fused file.

    From the file's fuse-time report data (:func:`load`) when it is valid for this report (the
    default main filter, or the one it was made for; a file by reference, its session checked to be
    the one fused: size and its own CRCs), else from the samples (every CRC checked): the same page
    either way (tests/reports/test_report_cache.py). ``omotion report`` and ``omotion run`` both come
    here, so the two cannot choose differently.

    Parameters
    ----------
    fused : the fused.mcap.
    main_filter : the filter shown with its ±2σ band (default: the file's first).
    source_session : the referenced session.mcap, when not where the file says.
    lang, segment : as for :func:`omotion.reports.html.build_report`.
    head : the file's :class:`~omotion.mcap.reader.FusedHeader` when the caller has read it.
    provenance, calibration_error : what the report shows instead of the file's provenance record
        and beside its calibration (``omotion run``: its own provenance and why the calibration
        failed, which the file does not hold).
    from_samples : called instead of reading the file's samples when its report data is not used
        (``omotion run``: the estimates it still holds).

    Raises
    ------
    MainFilterNotInFile
        ``main_filter`` is none of the file's filters (the samples path).
    """
    from pathlib import Path

    from .reader import read_fused_header

    fused = Path(fused)
    if head is None:
        head = read_fused_header(fused, data_section_crc=False)
    rep = _from_cache(head, fused, main_filter, source_session, lang, segment, provenance, calibration_error)
    if rep is not None:
        return rep
    if from_samples is not None:
        return from_samples()
    return _from_samples(fused, main_filter, source_session, lang, segment, provenance, calibration_error)


def _from_cache(
    head: Any,
    fused: Any,
    main_filter: str | None,
    source_session: Any,
    lang: str,
    segment: Any,
    provenance: Mapping[str, Any] | None,
    calibration_error: str,
) -> Any:
    """The report from the file's report data when it has valid data for this report, else None
    (the reason in the log).
    """
    from ..reports.html import build_report_from_cache
    from .schemas import META_SOURCE
    from .source import SourceSession, resolve_source

    cache, why = load(head.meta, head.summary, str(fused))
    if cache is not None and META_SOURCE not in head.meta:
        cache, why = None, "no referenced session"
    if cache is not None and main_filter and not main_filter.strip() == cache.main_filter == cache.filters[0]:
        cache, why = None, f"report data made for main filter {cache.main_filter}"
    if cache is None:
        report_log.info("%s: reading the samples (%s)", fused.name, why)
        return None
    # no sample of the session is read: it is checked to be the file fused (size and its own CRCs)
    record = SourceSession.from_dict(head.meta[META_SOURCE], f"{fused}: {META_SOURCE}")
    resolve_source(record, fused, source_session, identity_only=True)
    report_log.info("%s: report from the report data written at fuse time", fused.name)
    return build_report_from_cache(
        cache,
        head.info,
        head.qc,
        head.calibration,
        provenance=head.provenance if provenance is None else provenance,
        calibration_error=calibration_error,
        lang=lang,
        segment=segment,
    )


def _from_samples(
    fused: Any,
    main_filter: str | None,
    source_session: Any,
    lang: str,
    segment: Any,
    provenance: Mapping[str, Any] | None,
    calibration_error: str,
) -> Any:
    """The report computed from the file's samples (and its session's, by reference)."""
    from ..reports.html import REPORT_TOPICS, build_report
    from .reader import read_fused

    fs = read_fused(fused, topics=REPORT_TOPICS, session=source_session)
    oris = dict(fs.orientations)
    if main_filter:
        from ..fusion.base import canonical_name

        main_filter = main_filter.strip()
        if main_filter not in oris:  # an old filter name for a file written after the rename (warns)
            main_filter = canonical_name(main_filter)
        if main_filter not in oris:
            raise MainFilterNotInFile(
                f"filter {main_filter!r} is not in the file; its filters: {', '.join(oris)}"
            )
        oris = {main_filter: oris[main_filter], **{k: v for k, v in oris.items() if k != main_filter}}
    return build_report(
        fs.recording,
        oris,
        fs.calibration,
        provenance=dict(fs.provenance or {}) if provenance is None else provenance,
        calibration_error=calibration_error,
        main_filter=main_filter,
        lang=lang,
        segment=segment,
    )
