"""What the session figures draw, as data: at full resolution, or reduced to what is drawn.

:func:`figure_data` collects the series each figure of a session report draws (the main filter's
angles and its ±2σ band edges, the truth, the flag masks, every filter's angles, the main axis with
its repetitions' peaks, the errors against truth, the raw field). :func:`reduce` keeps of them only
what the figures use: each time series as its min/max envelope at the pixel columns of its panel
(:func:`~omotion.reports.figures.envelope` at :func:`~omotion.reports.figures.time_columns`), the
magnetometer cloud as its drawn subsample (:func:`~omotion.reports.figures.cloud_indices`). An
envelope has at most two points per column, which :func:`~omotion.reports.figures.envelope` passes
through unchanged, so :func:`draw` of the reduced data draws the same figures as of the full data (the
same SVG bytes: tested). The reduced data of a 1-hour session is ~0.5 MB whatever its length; it is
written into fused.mcap at fuse time (:mod:`omotion.mcap.report_cache`).

No file is read or written here, nothing is computed that the analysis owns.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._spill import blocks, release_rows
from ..records import Calibration, Orientation, Recording
from . import figures as F
from .analysis_types import SessionAnalysis

__all__ = ["FigureData", "figure_data", "reduce", "draw"]

_FLAG_MASKS = ("mag_disturbed", "acc_rejected")
_QUANTITIES = ("total", "heading", "inclination")


@dataclass(frozen=True)
class FigureData:
    """The series of a session report's figures (seconds, degrees, µT).

    ``t_*``: each figure's time base, (N,) at full resolution or (M ≤ 2 × columns,) reduced; ``euler``
    (N, 3) the main filter's angles, ``sigma`` its 1σ (N, 3) at full resolution, ``band`` its ±2σ
    edges ((M, 3), (M, 3)) reduced (the envelope of the edges is not the edges of the envelopes), ``truth``
    (N, 3) or None, ``masks`` per-sample flags of the main filter (bool); ``eulers`` every filter's
    angles in the file's order (the comparison, None with one filter) and ``truth_comparison``;
    ``rom_angle`` the main axis (unwrapped) with ``peak_deg`` the angle at each repetition's peak (None
    without repetitions); ``errors`` filter → {total, heading, inclination} (None without truth);
    ``mag_raw`` the raw field drawn (None without one); ``heading_available`` of the main filter.
    """

    heading_available: bool
    t_orientation: np.ndarray
    euler: np.ndarray
    sigma: np.ndarray | None = None
    band: tuple[np.ndarray, np.ndarray] | None = None
    truth: np.ndarray | None = None
    masks: dict[str, np.ndarray] = field(default_factory=dict)
    t_comparison: np.ndarray | None = None
    eulers: dict[str, np.ndarray] | None = None
    truth_comparison: np.ndarray | None = None
    t_rom: np.ndarray | None = None
    rom_angle: np.ndarray | None = None
    peak_deg: np.ndarray | None = None
    t_errors: np.ndarray | None = None
    errors: dict[str, dict[str, np.ndarray]] | None = None
    mag_raw: np.ndarray | None = None


def figure_data(
    rec: Recording,
    oris: Mapping[str, Orientation],
    a: SessionAnalysis,
    series: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    truth_deg: np.ndarray | None = None,
) -> FigureData:
    """The full-resolution series of the figures of :func:`~omotion.reports.html.build_report`
    (``series`` and ``truth_deg`` as it computed them: None without truth).
    """
    from .motion import axis_angle_deg

    t = rec.t_s
    main = oris[a.main_filter]
    e = np.asarray(main.euler_deg, dtype=float)
    masks = flag_masks(main)
    kw: dict[str, Any] = {}
    if len(oris) > 1:
        eulers = {k: o.euler_deg for k, o in oris.items()}
        kw.update(t_comparison=t, eulers=eulers, truth_comparison=truth_deg)
    if a.rom and a.repetitions is not None:
        angle = axis_angle_deg(main, a.repetitions.axis)
        peaks = F.peak_angles(t, angle, a.repetitions) if a.repetitions.count else None
        kw.update(t_rom=t, rom_angle=angle, peak_deg=peaks)
    if a.errors and series is not None:
        kw.update(t_errors=t, errors={k: {q: v[q] for q in _QUANTITIES} for k, v in series.items()})
    mag = drawn_field(rec)
    return FigureData(
        heading_available=bool(main.heading_available),
        t_orientation=t,
        euler=e,
        sigma=main.sigma_deg,
        truth=truth_deg,
        masks=masks,
        mag_raw=mag,
        **kw,
    )


def flag_masks(main: Orientation) -> dict[str, np.ndarray]:
    """The main filter's per-sample flags drawn on the orientation figure (name → (N,) bool)."""
    return {k: np.asarray(v, bool) for k, v in main.flags.items() if k in _FLAG_MASKS}


def drawn_field(rec: Recording) -> np.ndarray | None:
    """The raw field (N, 3) µT the report draws (None without a finite magnetometer sample; read
    block by block up to the first finite row, a spilled recording's rows released after each).
    """
    if rec.mag is None:
        return None
    for lo, hi in blocks(rec.mag):
        if np.isfinite(rec.mag[lo:hi]).all(axis=1).any():
            return rec.mag
    return None


class TimeBase:
    """A session's time base as the pixel columns of its figures' panels (:func:`F.envelope_columns`
    at each of :func:`~omotion.reports.figures.time_columns`' counts), computed once from the
    (N,) times ``t``, which are not kept, or from the recording's ``time_ns`` (``t`` None: the
    seconds made block by block, :class:`~omotion.reports.figures.Columns`, no (N,) time made): what
    the fuse-time report data envelopes every series on (:class:`omotion.mcap.report_cache.ReportData`),
    the same outputs as from the times themselves.
    """

    def __init__(self, t: np.ndarray | None, *, time_ns: np.ndarray | None = None) -> None:
        counts = sorted(set(F.time_columns().values()))
        if t is not None:
            t = np.asarray(t, dtype=float)
        self._columns = {c: F.envelope_columns(t, c, time_ns=time_ns) for c in counts}
        self.n = next(iter(self._columns.values())).n

    def columns(self, count: int) -> F.Columns:
        return self._columns[count]


def _cols(t: np.ndarray | TimeBase | F.Columns, columns: int) -> F.Columns:
    """The columns of ``columns`` pixels on time base ``t`` (times, a :class:`TimeBase`, or the
    columns themselves).
    """
    if isinstance(t, F.Columns):
        return t
    if isinstance(t, TimeBase):
        return t.columns(columns)
    return F.envelope_columns(np.asarray(t, dtype=float), columns)


def _envelope(t: np.ndarray | TimeBase | F.Columns, columns: int, *ys: np.ndarray) -> tuple[np.ndarray, ...]:
    cols = _cols(t, columns)
    return (cols.t_out, *[F.envelope_of(cols, y) for y in ys])


def _columns3(
    t: np.ndarray | TimeBase | F.Columns, columns: int, a: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(t_out, (M, 3)) of the three columns of ``a`` (N, 3) enveloped apart (each column read a step
    of columns at a time as float64 by :func:`~omotion.reports.figures.envelope_of`: an (N, 3)
    float32 record, or one in a spilled store, gives the same values without an (N,) float64 copy,
    nor every page of it in memory).
    """
    cols = _cols(t, columns)
    a = np.asarray(a)
    return cols.t_out, np.column_stack([F.envelope_of(cols, a[:, i]) for i in range(3)])


def reduce(fd: FigureData) -> FigureData:
    """``fd`` reduced to what its figures draw (see the module docstring); :func:`draw` of the result
    draws the same figures. The parts one at a time: :func:`reduce_orientation`,
    :func:`reduce_comparison`, :func:`reduce_rom`, :func:`reduce_errors` (the fuse-time report data
    calls them per filter, as each is written).
    """
    kw: dict[str, Any] = reduce_orientation(fd.t_orientation, fd.euler, fd.sigma, fd.truth, fd.masks)
    if fd.band is not None and fd.sigma is None:
        kw["band"] = fd.band
    if fd.eulers is not None and fd.t_comparison is not None:
        eulers = {}
        for k, v in fd.eulers.items():
            t_c, eulers[k] = reduce_comparison(fd.t_comparison, v)
        tc = (
            None
            if fd.truth_comparison is None
            else reduce_comparison(fd.t_comparison, fd.truth_comparison)[1]
        )
        kw.update(t_comparison=t_c, eulers=eulers, truth_comparison=tc)
    if fd.rom_angle is not None and fd.t_rom is not None:
        kw.update(reduce_rom(fd.t_rom, fd.rom_angle, fd.peak_deg))
    if fd.errors is not None and fd.t_errors is not None:
        t_e, errors = reduce_errors(fd.t_errors, fd.errors.items())
        kw.update(t_errors=t_e, errors=errors)
    mag = None if fd.mag_raw is None else reduce_cloud(fd.mag_raw)
    return dataclasses.replace(fd, sigma=None, mag_raw=mag, **kw)


def reduce_orientation(
    t: np.ndarray,
    euler: np.ndarray,
    sigma: np.ndarray | None,
    truth: np.ndarray | None,
    masks: Mapping[str, np.ndarray],
) -> dict[str, Any]:
    """The orientation figure's series reduced (the :class:`FigureData` fields ``t_orientation``,
    ``euler``, ``band`` (when ``sigma`` is given), ``truth``, ``masks``): ``euler``, ``sigma`` and
    ``truth`` (N, 3) degrees (float32 or float64: one angle at a time as float64), ``masks`` name →
    (N,) bool.
    """
    c = F.time_columns()["orientation"]
    cols = _cols(t, c)
    t_o, e_red = _columns3(cols, c, euler)
    out: dict[str, Any] = {"t_orientation": t_o, "euler": e_red}
    if sigma is not None:  # each edge as orientation_figure computes it, one angle at a time
        lows, highs = [], []
        for i in range(3):  # one edge at a time (each edge's envelope depends on it alone)
            lows.append(F.envelope_of(cols, _edge(euler, sigma, i, -1)))
            highs.append(F.envelope_of(cols, _edge(euler, sigma, i, 1)))
        out["band"] = (np.column_stack(lows), np.column_stack(highs))
    out["truth"] = None if truth is None else _columns3(cols, c, truth)[1]
    out["masks"] = {k: F.mask_envelope_of(cols, np.asarray(m, bool))[1] for k, m in masks.items()}
    return out


def _edge(euler: np.ndarray, sigma: np.ndarray, i: int, sign: int) -> Callable[[int, int], np.ndarray]:
    """Angle ``i``'s ±2σ edge, ``e - 2 * s`` (``sign`` -1) or ``e + 2 * s`` (+1), as ``part(lo, hi)``
    (:data:`~omotion.reports.figures.Series`): samples ``lo .. hi - 1`` as float64, made from those
    rows of the (N, 3) records (float32 or float64; element-wise, so the numbers of the whole
    columns), the rows released when the records are in a spilled store. No (N,) edge is made.
    """

    def part(lo: int, hi: int) -> np.ndarray:
        s = np.asarray(sigma[lo:hi, i], dtype=float) * 2
        e = np.asarray(euler[lo:hi, i], dtype=float)
        out = (np.subtract if sign < 0 else np.add)(e, s)
        release_rows(euler, lo, hi)
        release_rows(sigma, lo, hi)
        return out

    return part


def reduce_comparison(t: np.ndarray, euler: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t_out, (M, 3)) of one filter's angles (or the truth's) on the comparison figure."""
    return _columns3(t, F.time_columns()["comparison"], euler)


def reduce_rom(t: np.ndarray, angle: np.ndarray, peak_deg: np.ndarray | None) -> dict[str, Any]:
    """The range-of-motion figure's series reduced (``t_rom``, ``rom_angle``, ``peak_deg``)."""
    t_r, a = _envelope(t, F.time_columns()["rom"], angle)
    return {"t_rom": t_r, "rom_angle": a, "peak_deg": peak_deg}


def reduce_cloud(mag_raw: np.ndarray) -> np.ndarray:
    """The drawn rows of the raw field (:func:`~omotion.reports.figures.cloud_indices`), taken block
    by block (a spilled recording's rows released after each: the kernel maps the pages around each
    row read, ~all of them for 4 000 rows spread over a day).
    """
    idx = F.cloud_indices(mag_raw)
    out = np.empty((len(idx), *np.shape(mag_raw)[1:]))
    for lo, hi in blocks(mag_raw):
        a, b = np.searchsorted(idx, [lo, hi])
        if b > a:
            out[a:b] = np.asarray(mag_raw[idx[a:b]], dtype=float)
    return out


def reduce_errors(
    t_s: np.ndarray, series: Iterable[tuple[str, Mapping[str, np.ndarray]]]
) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """(t_out, filter → {total, heading, inclination} reduced) of the error figure's series, one filter
    at a time (``series`` may be a generator: one filter's full series held at a time; each series'
    envelope depends on it alone, so this is :func:`reduce`'s result).
    """
    cols = _cols(t_s, F.time_columns()["errors"])
    t_out = cols.t_out[:0]
    out: dict[str, dict[str, np.ndarray]] = {}
    for name, s in series:
        red = (cols.t_out, *[F.envelope_of(cols, s[q]) for q in _QUANTITIES])
        t_out, out[name] = red[0], dict(zip(_QUANTITIES, red[1:], strict=True))
    return t_out, out


def draw(fd: FigureData, cal: Calibration | None, a: SessionAnalysis, lang: str = "en") -> dict[str, Any]:
    """The report's figures (name → :class:`~omotion.reports.svgplot.Figure`), every word in ``lang``."""
    figs: dict[str, Any] = {}
    if fd.mag_raw is not None:
        m = cal.mag if cal is not None else None
        figs["mag"] = F.mag_cloud_figure(
            fd.mag_raw,
            None,
            offset_ut=m.offset_ut if m else None,
            fitting=m.fitting if m else None,
            field_ut=m.field_ut if m else None,
            calibrate=m is not None,
            lang=lang,
        )
    span_flags = [f for f in a.flags if f.source == "ingest" and f.spans_s]
    figs["orientation"] = F.orientation_figure(
        fd.t_orientation,
        fd.euler,
        sigma_deg=fd.sigma,
        band_deg=fd.band,
        truth_deg=fd.truth,
        flag_masks=fd.masks,
        flag_spans=span_flags,
        filter_name=a.main_filter,
        heading_available=fd.heading_available,
        lang=lang,
    )
    if fd.eulers is not None and fd.t_comparison is not None:
        figs["comparison"] = F.comparison_figure(
            fd.t_comparison,
            fd.eulers,
            truth_deg=fd.truth_comparison,
            heading_available=fd.heading_available,
            lang=lang,
        )
    if fd.rom_angle is not None and fd.t_rom is not None and a.rom and a.repetitions is not None:
        figs["rom"] = F.rom_figure(
            fd.t_rom, fd.rom_angle, a.rom, a.repetitions, peak_deg=fd.peak_deg, lang=lang
        )
    if fd.errors is not None and fd.t_errors is not None:
        figs["errors"] = F.error_figure(fd.t_errors, fd.errors, lang=lang)
    return figs
