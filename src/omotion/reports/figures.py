"""Report figures: pure functions returning a :class:`~omotion.reports.svgplot.Figure` (numbers in,
a figure out; no file read, nothing computed that the analysis owns), written as SVG by
:func:`figure_svg` without matplotlib (docs/decisions.md "Report under 2 seconds": matplotlib's import,
artists and SVG writer were ~3.5 s of CPU of a 1-hour report).

Angles in degrees, time in seconds since the first sample, magnetic field in µT. Long sessions are
drawn from a min/max envelope with one bucket per pixel column of the drawn axes (:func:`envelope`,
:func:`columns_of`), so a 1-hour session plots as fast as a 1-minute one and no spike is lost (a
naive stride would drop them).

Accessible (issue 14 item 6): every colour comes from :data:`PALETTE` (Okabe–Ito, readable with the
common colour-vision deficiencies; the test checks the pairwise CIELAB distances under simulated
protanopia, deuteranopia and tritanopia), series also differ by line style (:data:`SERIES_STYLES`),
and every text is at least :data:`MIN_FONT_PT` at the size the figure is printed (figures are
:data:`FIGURE_WIDTH_IN` wide and placed at that width in the PDF).

Every word drawn comes from the message catalog (:mod:`.i18n`) in the figure's ``lang``, and axis
numbers follow the language (decimal comma in Turkish). Text taken from an input file passes through
:func:`safe_label`. SVG output (:func:`figure_svg`) has no comment, text as glyph outlines (no fonts
needed), no date and no creator URL, so it can be inlined into a self-contained page.

:func:`_new` and :func:`figure_svg` still take matplotlib figures for the figure builders of other
modules (joint angles, segments); matplotlib is imported only then.
"""

from __future__ import annotations

import io
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .._spill import READ_BLOCK, blocks, release_rows, row_spans
from ..conventions import NS_PER_S
from ..errors import ReportError
from . import i18n as I
from ._text import shorten
from .analysis_types import AXES, AxisRange, FlagSummary, RepetitionResult
from .svgplot import Axes, Figure

#: Okabe & Ito (2008), "Color universal design": the one palette of every figure and of the flag
#: swatches of the page.
PALETTE = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky_blue": "#56B4E9",
    "bluish_green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish_purple": "#CC79A7",
}
#: Lines of series drawn together (filters, axes), in order: the four Okabe–Ito colours with at least
#: 3:1 contrast against white (WCAG 2.1 non-text contrast); the truth is black.
SERIES_COLOURS = tuple(PALETTE[k] for k in ("blue", "vermillion", "bluish_green", "reddish_purple"))
#: Line styles of the same series (a fifth filter gets the first colour with the fifth style): a
#: series is told apart by its dashes too, in grey print and for any colour vision.
SERIES_STYLES = (
    "solid",
    (0, (7, 1.5, 1.5, 1.5)),
    (0, (1.5, 1.2)),
    (0, (9, 2, 1.5, 2, 1.5, 2)),
    (0, (12, 3)),
)
#: The truth: black and dashed (the captions say "dashed"), drawn under the estimates.
TRUTH_COLOUR = PALETTE["black"]
TRUTH_STYLE = (0, (4, 1.5))
#: Shading of the quality flags (translucent areas, also named in the legend).
FLAG_COLOURS = {
    "gap": "#999999",
    "saturation": PALETTE["vermillion"],
    "skipped_rows": PALETTE["reddish_purple"],
    "repaired_rows": PALETTE["yellow"],
    "mag_disturbed": PALETTE["orange"],
    "acc_rejected": PALETTE["sky_blue"],
}
_FLAG_COLOURS = FLAG_COLOURS  # the former name (html.py's flag swatches)

#: Width of every session figure, inches; the PDF places figures at this width (scale 1), the HTML
#: page scales them to its column.
FIGURE_WIDTH_IN = 7.0
#: Smallest text of a figure at print size, points.
MIN_FONT_PT = 8.0
#: Text sizes (points at print size): ticks, labels, legends, titles.
FONT_PT = 8.5
TITLE_PT = 9.0
#: Resolution the SVG is written at (raster parts) and the envelope's pixel columns are counted at.
SVG_DPI = 120
#: Buckets of :func:`envelope` when no axes is given (≈ the pixel columns of a full-width axes).
MAX_BUCKETS = 700
#: Most points of a magnetometer cloud drawn (rasterised inside the SVG: thousands of vector dots would
#: make the page heavy without showing more).
MAX_CLOUD_POINTS = 4000


class _Words(dict):
    """A language's catalog in which a missing key is a :class:`~omotion.errors.ReportError` naming it
    (not a bare KeyError from deep inside a figure).
    """

    def __init__(self, lang: str) -> None:
        super().__init__(I.messages(lang))
        self.lang = lang

    def __missing__(self, key: str) -> str:
        raise ReportError("message catalog has no key for a figure", where=f"lang {self.lang}", found=key)


def series_style(k: int) -> dict:
    """Colour and line style of the ``k``-th series (0-based) of a figure."""
    return {
        "color": SERIES_COLOURS[k % len(SERIES_COLOURS)],
        "linestyle": SERIES_STYLES[k % len(SERIES_STYLES)],
    }


def columns_of(ax) -> int:
    """Pixel columns of ``ax`` in the SVG (its width at :data:`SVG_DPI`): the envelope's buckets."""
    return max(1, int(round(ax.figure.get_figwidth() * ax.get_position().width * SVG_DPI)))


def safe_label(text: object, max_len: int = 60) -> str:
    """A label safe to draw: letters, digits, space and ``._-+()/:,#°σ±`` only, at most ``max_len``
    characters, a longer one cut with "…" (the full text is in the page's tables).
    """
    s = re.sub(r"[^\w .\-+()/:,#°σ±]", "_", str(text), flags=re.UNICODE)
    return shorten(s, max_len)


def envelope(t: np.ndarray, *ys: np.ndarray, max_buckets: int = MAX_BUCKETS):
    """Min/max envelope decimation for plotting: one bucket per pixel column.

    Parameters
    ----------
    t : (N,) float
        Time, increasing.
    *ys : (N,) float
        Series on the same time base (NaN allowed).
    max_buckets : int
        Columns: the time span [t[0], t[-1]] is cut into this many equal columns (the pixel columns
        of the axes, :func:`columns_of`). Series of at most ``2 * max_buckets`` samples are returned
        unchanged.

    Returns
    -------
    t_out, *ys_out : (M,) float
        For each column that has samples, two points (its first and last sample time) holding the
        column's min and max in the order they occur, so the drawn line reaches every extreme of
        every pixel column. A column with no samples (a gap) gives no point.
    """
    cols = envelope_columns(t, max_buckets)
    return (cols.t_out, *[envelope_of(cols, y) for y in ys])


#: Pixel columns per step of :func:`envelope_of` (its index table and gathered values are made for
#: this many columns at a time: ~1/12 of a day's session at 739 columns, not the whole) ...
ENVELOPE_COLUMNS_STEP = 64
#: ... and at most this many samples' worth of them (by the widest column; at least one column): a
#: day at 100 Hz on 498 columns is ~17,000 samples a column, 64 of them an 8.9 MB int64 table
#: and as many gathered values; 2^19 keeps each at 4 MB (the same numbers at any step)
ENVELOPE_STEP_SAMPLES = 1 << 19


class Columns:
    """The pixel columns of :func:`envelope` on one time base (:func:`envelope_columns`): ``t_out``
    (M,) the output times, ``starts`` / ``ends`` / ``sizes`` the columns' sample ranges (None when
    the series are passed through unchanged: at most 2 × columns samples), ``regular`` whether
    the columns are of about equal size (the index-table path). Made once per time base and number
    of columns, used for every series on it (:func:`envelope_of`): no (N,) time held.

    ``t`` (N,) s increasing, or None with ``time_ns`` (N,) int64 increasing: the times
    ``(time_ns - time_ns[0]) / NS_PER_S`` (``Recording.t_s``) made ``block`` samples at a time where
    they are needed (the columns' bounds found in each block: the same columns, no (N,) time made).
    """

    def __init__(
        self,
        t: np.ndarray | None,
        max_buckets: int,
        *,
        time_ns: np.ndarray | None = None,
        block: int = READ_BLOCK,
    ) -> None:
        times = _Seconds(t, time_ns)
        self.n = n = times.n
        self.starts = self.ends = self.sizes = None
        self.regular = False
        if n <= 2 * max_buckets:
            self.t_out = times.whole()
            return
        bounds = np.linspace(times.at(np.array([0]))[0], times.at(np.array([n - 1]))[0], max_buckets + 1)
        edges = np.append(times.searchsorted(bounds[:-1], block), n)  # _bucket_edges(t, max_buckets)
        starts = np.unique(edges[:-1])  # empty columns (gaps) dropped
        ends = np.append(starts[1:], n)
        sizes = ends - starts
        self.t_out = np.column_stack([times.at(starts), times.at(ends - 1)]).ravel()
        self.starts, self.ends, self.sizes = starts, ends, sizes
        # columns of about equal size (no rate change inside the session): a (columns, widest)
        # index table, each row its column's samples padded with the column's last one (a repeat
        # after it changes neither the extremes nor which comes first), and argmin/argmax along
        # the rows
        self.widest = int(sizes.max())
        self.regular = self.widest <= 2 * max(1, int(np.median(sizes)))


class _Seconds:
    """A time base in seconds: the (N,) array ``t``, or ``(time_ns - time_ns[0]) / NS_PER_S`` made
    where needed from ``time_ns`` (element-wise: the numbers of the whole array; a spilled
    recording's times released after each block read).
    """

    def __init__(self, t: np.ndarray | None, time_ns: np.ndarray | None) -> None:
        self.t = None if t is None else np.asarray(t, dtype=float)
        self.ns = None if t is not None or time_ns is None else np.asarray(time_ns)
        if self.t is None and self.ns is None:
            raise ReportError(
                "no time base given", where="figures.Columns", expected="t or time_ns", found="none"
            )
        self.n = len(self.t) if self.t is not None else len(self.ns)

    def at(self, idx: np.ndarray) -> np.ndarray:
        """The times of samples ``idx`` (an integer array)."""
        if self.t is not None:
            return self.t[idx]
        return (self.ns[idx] - self.ns[0]) / NS_PER_S

    def part(self, lo: int, hi: int) -> np.ndarray:
        if self.t is not None:
            return self.t[lo:hi]
        out = (self.ns[lo:hi] - self.ns[0]) / NS_PER_S
        release_rows(self.ns, lo, hi)
        return out

    def whole(self) -> np.ndarray:
        if self.t is not None:
            return self.t
        return self.part(0, self.n) if self.n else np.zeros(0)

    def searchsorted(self, v: np.ndarray, block: int = READ_BLOCK) -> np.ndarray:
        """``np.searchsorted(t, v)`` (side "left": how many times are below each value), counted
        ``block`` samples at a time (the times increase: the counts of the blocks add up).
        """
        if self.t is not None:
            return np.searchsorted(self.t, v)
        out = np.zeros(len(v), dtype=np.intp)
        block = max(1, int(block))
        for lo in range(0, self.n, block):
            out += np.searchsorted(self.part(lo, min(self.n, lo + block)), v)
        return out


def envelope_columns(
    t: np.ndarray | None, max_buckets: int = MAX_BUCKETS, *, time_ns: np.ndarray | None = None
) -> Columns:
    """The :class:`Columns` of :func:`envelope` on time base ``t`` ((N,) s, increasing), or on the
    times of ``time_ns`` (the recording's, (N,) int64; ``t`` None) without an (N,) time made.
    """
    return Columns(t, max_buckets, time_ns=time_ns)


#: A series of :func:`envelope_of`: an (N,) array (any float or bool dtype, any stride: a column of
#: an (N, 3) record, in a spilled store or not) or ``part(lo, hi)``, samples ``lo .. hi - 1`` as a
#: float64 array (a series made on the fly, e.g. a ±2σ edge).
Series = np.ndarray | Callable[[int, int], np.ndarray]


def _reader(y: Series) -> Callable[[int, int], np.ndarray]:
    """``part(lo, hi)``: samples ``lo .. hi - 1`` of ``y`` as a contiguous float64 array (the values
    of ``np.asarray(y, dtype=float)[lo:hi]``: the conversion is element-wise), the rows read released
    from the process when ``y`` lives in a spilled store (:func:`omotion._spill.release_rows`).
    """
    if callable(y):
        return lambda lo, hi: np.ascontiguousarray(y(lo, hi), dtype=float)
    y = np.asarray(y)

    def part(lo: int, hi: int) -> np.ndarray:
        out = np.ascontiguousarray(y[lo:hi], dtype=float)
        release_rows(y, lo, hi)
        return out

    return part


def _all_finite(part: Callable[[int, int], np.ndarray], n: int, block: int = READ_BLOCK) -> bool:
    """``np.isfinite(y).all()`` of the series read by ``part``, ``block`` samples at a time."""
    return all(bool(np.isfinite(part(lo, hi)).all()) for lo, hi in row_spans(n, block))


def envelope_of(cols: Columns, y: Series, step: int | None = None) -> np.ndarray:
    """One series' output of :func:`envelope` on the columns ``cols`` (``y`` (N,) on their time
    base, a :data:`Series`), computed ``step`` columns at a time (default: :data:`ENVELOPE_COLUMNS_STEP`
    columns of at most :data:`ENVELOPE_STEP_SAMPLES` samples in all): each column's extremes from its
    own samples, so the same numbers with any ``step`` (tests/reports/test_report_side_memory.py).

    ``y`` is read one step's samples at a time, converted to float64 then: no (N,) float64 copy of
    it is made (a column of a float32 record, a mask, an edge made on the fly); the choice between
    the index-table path and the ``reduceat`` path is the whole series' (whether every sample is
    finite: a first pass, block by block), as on the whole array.
    """
    part = _reader(y)
    if cols.starts is None:
        return part(0, cols.n)
    starts, ends, sizes, n = cols.starts, cols.ends, cols.sizes, cols.n
    k = len(starts)
    if step is None:
        step = min(ENVELOPE_COLUMNS_STEP, ENVELOPE_STEP_SAMPLES // max(1, cols.widest))
    step = max(1, int(step))
    out = np.empty((k, 2))
    if cols.regular and _all_finite(part, n):
        span = np.arange(cols.widest)
        for c0 in range(0, k, step):
            c1 = min(k, c0 + step)
            a, b = int(starts[c0]), int(ends[c1 - 1])
            values = part(a, b)
            table = np.minimum(starts[c0:c1, None] - a + span, (ends[c0:c1] - 1 - a)[:, None])
            m = values[table]
            del table, values
            jmin, jmax = m.argmin(axis=1), m.argmax(axis=1)
            rows = np.arange(c1 - c0)
            lo, hi = m[rows, jmin], m[rows, jmax]
            first_is_min = jmin <= jmax
            out[c0:c1, 0] = np.where(first_is_min, lo, hi)
            out[c0:c1, 1] = np.where(first_is_min, hi, lo)
        return out.ravel()
    # non-finite samples (NaN, ±inf) are ignored, as in :func:`envelope_reference`; a column of an
    # (N, 3) array is copied first (the reductions run several times faster on contiguous data)
    for c0 in range(0, k, step):
        c1 = min(k, c0 + step)
        a, b = int(starts[c0]), int(ends[c1 - 1])
        part_ = part(a, b)
        at = starts[c0:c1] - a
        lo = np.fmin.reduceat(part_, at)  # NaN only for a bucket with no finite sample
        hi = np.fmax.reduceat(part_, at)
        if np.isinf(lo).any() or np.isinf(hi).any():  # an infinite sample shows in its bucket's min/max
            part_ = np.where(np.isfinite(part_), part_, np.nan)
            lo = np.fmin.reduceat(part_, at)
            hi = np.fmax.reduceat(part_, at)
        # first occurrence of each bucket's min and max (NaN never compares equal: all-NaN → n)
        pos = np.arange(a, b)
        imin = np.minimum.reduceat(np.where(part_ == np.repeat(lo, sizes[c0:c1]), pos, n), at)
        imax = np.minimum.reduceat(np.where(part_ == np.repeat(hi, sizes[c0:c1]), pos, n), at)
        first_is_min = imin <= imax
        out[c0:c1, 0] = np.where(first_is_min, lo, hi)
        out[c0:c1, 1] = np.where(first_is_min, hi, lo)
    return out.ravel()


def envelope_reference(t: np.ndarray, *ys: np.ndarray, max_buckets: int = MAX_BUCKETS):
    """Slow reference of :func:`envelope` (one Python step per column, each column's samples found
    by comparing times with the column's bounds); same parameters and result.
    """
    t = np.asarray(t, dtype=float)
    n = len(t)
    if n <= 2 * max_buckets:
        return (t, *[np.asarray(y, dtype=float) for y in ys])
    bounds = np.linspace(t[0], t[-1], max_buckets + 1)
    cols = []
    for c in range(max_buckets):
        upper = t <= bounds[c + 1] if c == max_buckets - 1 else t < bounds[c + 1]
        idx = np.flatnonzero((t >= bounds[c]) & upper)
        if len(idx):
            cols.append(idx)
    t_out = np.array([[t[i[0]], t[i[-1]]] for i in cols]).ravel()
    outs = []
    for y in ys:
        y = np.asarray(y, dtype=float)
        pts = []
        for idx in cols:
            v = y[idx]
            fin = np.isfinite(v)
            if not fin.any():
                pts += [np.nan, np.nan]
                continue
            imin = int(np.argmin(np.where(fin, v, np.inf)))
            imax = int(np.argmax(np.where(fin, v, -np.inf)))
            pts += [v[imin], v[imax]] if imin <= imax else [v[imax], v[imin]]
        outs.append(np.array(pts))
    return (t_out, *outs)


def _mask_envelope(t: np.ndarray, mask: np.ndarray, max_buckets: int = MAX_BUCKETS):
    """A boolean mask reduced like :func:`envelope`: a bucket is True if any sample in it is."""
    return mask_envelope_of(envelope_columns(t, max_buckets), mask)


def mask_envelope_of(cols: Columns, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_mask_envelope` on precomputed columns (:func:`envelope_columns`); ``mask`` (N,) bool
    (any stride) read a step at a time as float64 (:func:`envelope_of`).
    """
    t_out, m_out = cols.t_out, envelope_of(cols, mask)
    if len(t_out) == cols.n:
        return t_out, m_out > 0.5
    # envelope gives (first, last) per bucket with (min, max) or (max, min): any True → max is 1
    m2 = m_out.reshape(-1, 2).max(axis=1) > 0.5
    return t_out, np.repeat(m2, 2)


def _shade_flags(
    ax: Axes,
    t: np.ndarray,
    flag_masks: Mapping[str, np.ndarray],
    spans: Sequence[FlagSummary],
    labelled: set[str],
    L: Mapping[str, str],
) -> None:
    """Quality flags as full-height translucent spans: per-sample masks reduced per pixel column (a
    column is shaded when any of its samples is flagged), and flags known as spans only.
    """
    for name, mask in flag_masks.items():
        if not np.any(mask):
            continue
        tt, mm = _mask_envelope(t, mask, columns_of(ax))
        lab = None if name in labelled else safe_label(L.get(f"flag_{name}", name.replace("_", " ")))
        labelled.add(name)
        d = np.diff(np.concatenate(([0], mm.astype(np.int8), [0])))
        a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
        ax.vspans(tt[a], tt[b], color=FLAG_COLOURS.get(name, "#bbbbbb"), alpha=0.25, label=lab)
    for f in spans:
        if not f.spans_s or f.name in flag_masks:
            continue
        lab = None if f.name in labelled else safe_label(L.get(f"flag_{f.name}", f.label))
        labelled.add(f.name)
        sp = np.asarray(f.spans_s[:500], dtype=float).reshape(-1, 2)
        ax.vspans(
            sp[:, 0],
            np.maximum(sp[:, 1], sp[:, 0] + 1e-3),
            color=FLAG_COLOURS.get(f.name, "#bbbbbb"),
            alpha=0.3,
            label=lab,
        )


def _figure(height_in: float, name: str, lang: str) -> Figure:
    return Figure(
        FIGURE_WIDTH_IN,
        height_in,
        name=name,
        lang=I.check_lang(lang),
        font_pt=FONT_PT,
        title_pt=TITLE_PT,
        dpi=SVG_DPI,
    )


def _time_rows(fig: Figure, *, top: float, bottom: float) -> list[Axes]:
    """Three stacked panels on one shared time axis (roll/pitch/yaw or the error measures)."""
    rows = fig.grid(3, 1, left=0.105, right=0.985, top=top, bottom=bottom, hspace=0.14, sharex=True)
    return [r[0] for r in rows]


def _orientation_layout(lang: str) -> tuple[Figure, list[Axes]]:
    fig = _figure(4.7, "orientation", lang)
    return fig, _time_rows(fig, top=1 - 0.4 / 4.7, bottom=0.42 / 4.7)


def _comparison_layout(lang: str) -> tuple[Figure, list[Axes]]:
    fig = _figure(4.45, "comparison", lang)
    return fig, _time_rows(fig, top=1 - 0.3 / 4.45, bottom=0.42 / 4.45)


def _errors_layout(lang: str) -> tuple[Figure, list[Axes]]:
    fig = _figure(3.9, "errors", lang)
    return fig, _time_rows(fig, top=1 - 0.3 / 3.9, bottom=0.42 / 3.9)


def _rom_layout(lang: str) -> tuple[Figure, tuple[Axes, Axes]]:
    fig = _figure(2.45, "rom", lang)
    ((ax0, ax1),) = fig.grid(
        1, 2, width_ratios=[1, 3], left=0.095, right=0.985, top=0.87, bottom=0.18, wspace=0.25
    )
    return fig, (ax0, ax1)


def time_columns() -> dict[str, int]:
    """The envelope's pixel columns (:func:`columns_of`) of each time panel: ``orientation``,
    ``comparison``, ``errors`` (their three panels share a width) and ``rom`` (its time panel). A
    series reduced with :func:`envelope` at these columns draws as the series itself does (fuse-time
    envelopes, :mod:`omotion.reports.reduced`).
    """
    return {
        "orientation": columns_of(_orientation_layout("en")[1][0]),
        "comparison": columns_of(_comparison_layout("en")[1][0]),
        "errors": columns_of(_errors_layout("en")[1][0]),
        "rom": columns_of(_rom_layout("en")[1][1]),
    }


def _no_heading_note(ax: Axes, L: Mapping[str, str]) -> None:
    """Say on the yaw panel that there is no heading (drawn instead of a yaw line)."""
    ax.text(0.5, 0.5, L["fig_no_heading"], ha="center", va="center", color="#555555", coords="axes")


def _figure_legend(fig: Figure, axes, max_cols: int | None = 4) -> None:
    """One legend above the panels with the labelled items of every panel in ``axes`` (if any);
    at most ``max_cols`` columns (None: all in one row).
    """
    items = [it for ax in axes for it in ax.legend_handles()]
    if items:
        ncols = len(items) if max_cols is None else min(max_cols, len(items))
        dots = any(kind == "dot" for kind, _, _ in items)
        fig.legend(items, ncols, handlelength=3.0, markerscale=4.0 if dots else 1.0)


def _deg(L: Mapping[str, str], key: str) -> str:
    return f"{L.get(key, key)} (°)"


def orientation_figure(
    t_s: np.ndarray,
    euler_deg: np.ndarray,
    *,
    sigma_deg: np.ndarray | None = None,
    band_deg: tuple[np.ndarray, np.ndarray] | None = None,
    truth_deg: np.ndarray | None = None,
    flag_masks: Mapping[str, np.ndarray] | None = None,
    flag_spans: Sequence[FlagSummary] = (),
    filter_name: str = "paper",
    heading_available: bool = True,
    lang: str = "en",
) -> Figure:
    """Roll, pitch, yaw vs time with ±2σ bands (the paper's Fig. 6, 7) and shaded quality flags.

    Parameters
    ----------
    t_s : (N,) float
        Time, s.
    euler_deg : (N, 3) float
        Roll, pitch, yaw (intrinsic z-y'-x''), degrees.
    sigma_deg : (N, 3) float, optional
        1σ of each angle, degrees; the band drawn is ±2σ.
    band_deg : ((N, 3), (N, 3)) float, optional
        The band's lower and upper edges (``euler_deg ∓ 2 sigma_deg``) instead of ``sigma_deg``
        (reduced series: the envelope of the edges is not the edges of the envelopes).
    truth_deg : (N, 3) float, optional
        Truth angles, degrees (black, dashed).
    flag_masks : mapping name → (N,) bool, optional
        Per-sample flags, shaded.
    flag_spans : sequence of FlagSummary
        Flags known as spans only (gaps, saturation), shaded.
    lang : {"en", "tr"}
        Language of the labels and the axis numbers.
    """
    L = _Words(lang)
    fig, axs = _orientation_layout(lang)
    labelled: set[str] = set()
    e = np.asarray(euler_deg, dtype=float)
    t = np.asarray(t_s, dtype=float)
    main = series_style(0)
    has_band = sigma_deg is not None or band_deg is not None
    for i, (ax, name) in enumerate(zip(axs, AXES, strict=True)):
        series = [e[:, i]]
        if sigma_deg is not None:
            s = np.asarray(sigma_deg, dtype=float)[:, i]
            series += [e[:, i] - 2 * s, e[:, i] + 2 * s]
        elif band_deg is not None:
            series += [np.asarray(band_deg[0], dtype=float)[:, i], np.asarray(band_deg[1], dtype=float)[:, i]]
        if truth_deg is not None:
            series.append(np.asarray(truth_deg, dtype=float)[:, i])
        dec = envelope(t, *series, max_buckets=columns_of(ax))
        tt = dec[0]
        if name == "yaw" and not heading_available:
            _no_heading_note(ax, L)
        else:
            if has_band:
                ax.fill_between(
                    tt,
                    dec[2],
                    dec[3],
                    color=main["color"],
                    alpha=0.25,
                    label=L["fig_band"] if i == 0 else None,
                )
            ax.plot(tt, dec[1], linewidth=1.0, label=safe_label(filter_name) if i == 0 else None, **main)
            if truth_deg is not None:
                ax.plot(
                    tt,
                    dec[-1],
                    color=TRUTH_COLOUR,
                    linestyle=TRUTH_STYLE,
                    linewidth=0.8,
                    label=L["fig_truth"] if i == 0 else None,
                    zorder=1.9,
                )
        _shade_flags(ax, t, flag_masks or {}, flag_spans, labelled, L)
        ax.ylabel = _deg(L, name)
        ax.grid_axes = "xy"
    axs[-1].xlabel = L["fig_time_s"]
    _figure_legend(fig, axs)
    return fig


def comparison_figure(
    t_s: np.ndarray,
    eulers: Mapping[str, np.ndarray],
    *,
    truth_deg: np.ndarray | None = None,
    heading_available: bool = True,
    lang: str = "en",
) -> Figure:
    """Several filters' roll, pitch, yaw on one time axis (ours beside the reference: the paper's Fig. 8).

    Parameters
    ----------
    t_s : (N,) float
    eulers : mapping filter name → (N, 3) float degrees
        The first one is drawn on top; each filter its own colour and line style.
    truth_deg : (N, 3) float, optional
    lang : {"en", "tr"}
    """
    L = _Words(lang)
    fig, axs = _comparison_layout(lang)
    names = list(eulers)
    arrays = [np.asarray(eulers[name], dtype=float) for name in names]
    truth = np.asarray(truth_deg, dtype=float) if truth_deg is not None else None
    for i, (ax, axis) in enumerate(zip(axs, AXES, strict=True)):
        series = [e[:, i] for e in arrays] + ([truth[:, i]] if truth is not None else [])
        dec = envelope(t_s, *series, max_buckets=columns_of(ax))
        for k, name in enumerate(names):
            ax.plot(
                dec[0],
                dec[1 + k],
                linewidth=1.0,
                label=safe_label(name) if i == 0 else None,
                zorder=3 + len(names) - k,
                **series_style(k),
            )
        if truth is not None:
            ax.plot(
                dec[0],
                dec[-1],
                color=TRUTH_COLOUR,
                linestyle=TRUTH_STYLE,
                linewidth=0.8,
                label=L["fig_truth"] if i == 0 else None,
                zorder=1.9,
            )
        if axis == "yaw" and not heading_available:
            _no_heading_note(ax, L)
        ax.ylabel = _deg(L, axis)
        ax.grid_axes = "xy"
    axs[-1].xlabel = L["fig_time_s"]
    _figure_legend(fig, axs)
    return fig


def _ellipse_outline(center: np.ndarray, a_mat: np.ndarray, radius: float, dims: tuple[int, int]):
    """Outline of the projection on ``dims`` of the ellipsoid {center + A u : |u| = radius}."""
    p = a_mat[list(dims), :]
    cov = p @ p.T * radius**2
    w, v = np.linalg.eigh(cov)
    th = np.linspace(0, 2 * np.pi, 181)
    circ = np.column_stack([np.cos(th), np.sin(th)])
    pts = circ @ (v * np.sqrt(np.maximum(w, 0))).T
    return center[dims[0]] + pts[:, 0], center[dims[1]] + pts[:, 1]


def _cloud_panel(
    ax: Axes,
    pts: np.ndarray,
    dims: tuple[int, int],
    color: str,
    label: str | None,
    axis_prefix: str,
    title: str,
) -> None:
    """One 2-D projection of a field cloud: ``pts`` (K, 3) µT drawn on the ``dims`` plane."""
    names = "xyz"
    ax.scatter(pts[:, dims[0]], pts[:, dims[1]], color=color, alpha=0.4, size_pt2=2.0, label=label)
    ax.xlabel = f"{axis_prefix}{names[dims[0]]} (µT)"
    ax.ylabel = f"{axis_prefix}{names[dims[1]]} (µT)"
    ax.equal = True
    ax.grid_axes = "xy"
    ax.title = f"{title} {names[dims[0]]}-{names[dims[1]]}"


def cloud_indices(raw_ut: np.ndarray, seed: int = 0) -> np.ndarray:
    """Rows of a field cloud (N, 3) drawn: the finite ones, at most :data:`MAX_CLOUD_POINTS` of them
    (a seeded subsample, in row order).
    """
    raw = np.asarray(raw_ut)
    finite = np.empty(len(raw), dtype=bool)
    for lo, hi in blocks(raw):  # block by block (a spilled recording's rows released after each)
        finite[lo:hi] = np.isfinite(np.asarray(raw[lo:hi], dtype=float)).all(axis=1)
    count = int(np.count_nonzero(finite))
    if count <= MAX_CLOUD_POINTS:
        return np.flatnonzero(finite)
    # rng.choice(idx, k, replace=False) is idx[rng.choice(len(idx), k, replace=False)] (the same
    # draws): the chosen finite rows' indices found block by block, not the (N,) index array
    pos = np.sort(np.random.default_rng(seed).choice(count, MAX_CLOUD_POINTS, replace=False))
    out = np.empty(len(pos), dtype=np.intp)
    seen = 0
    for lo in range(0, len(finite), READ_BLOCK):
        rows = np.flatnonzero(finite[lo : lo + READ_BLOCK]) + lo
        a, b = np.searchsorted(pos, [seen, seen + len(rows)])
        out[a:b] = rows[pos[a:b] - seen]
        seen += len(rows)
    return out


def mag_cloud_figure(
    raw_ut: np.ndarray,
    calibrated_ut: np.ndarray | None = None,
    *,
    offset_ut: np.ndarray | None = None,
    fitting: np.ndarray | None = None,
    field_ut: float | None = None,
    seed: int = 0,
    calibrate: bool = False,
    lang: str = "en",
) -> Figure:
    """Raw and calibrated magnetometer clouds in the three 2-D projections (the paper's Fig. 1, 2, 5).

    Parameters
    ----------
    raw_ut : (N, 3) float
        Raw field, µT, sensor frame (NaN rows ignored).
    calibrated_ut : (N, 3) float, optional
        ``fitting · (raw − offset)``, µT.
    offset_ut, fitting, field_ut : optional
        The fitted model; draws the fitted ellipsoid over the raw cloud (the sphere of radius
        ``field_ut`` mapped back by ``fitting⁻¹``) and the sphere over the calibrated one.
    seed : int
        Seed of the subsampling of long clouds (deterministic).
    calibrate : bool
        Compute the calibrated cloud as ``fitting · (raw − offset)`` on the drawn points only (instead
        of passing ``calibrated_ut`` for every sample).
    lang : {"en", "tr"}
    """
    L = _Words(lang)
    raw = np.asarray(raw_ut, dtype=float)
    idx = cloud_indices(raw, seed)
    if calibrate and calibrated_ut is None and offset_ut is not None and fitting is not None:
        calibrated_ut = np.full_like(raw, np.nan)
        calibrated_ut[idx] = (raw[idx] - np.asarray(offset_ut, float)) @ np.asarray(fitting, float).T
    rows = 2 if calibrated_ut is not None else 1
    h = 2.4 * rows + 0.45
    fig = _figure(h, "mag", lang)
    axs = fig.grid(rows, 3, left=0.09, right=0.985, top=1 - 0.45 / h, bottom=0.4 / h, wspace=0.42, hspace=0.5)
    dims_list = ((0, 1), (0, 2), (1, 2))
    have_model = (
        offset_ut is not None and fitting is not None and field_ut is not None and np.isfinite(field_ut)
    )
    a_mat = np.linalg.inv(np.asarray(fitting, dtype=float)) if have_model else None
    cal = np.asarray(calibrated_ut, dtype=float) if calibrated_ut is not None else None
    raw_c, cal_c = PALETTE["vermillion"], PALETTE["blue"]
    for j, dims in enumerate(dims_list):
        ax = axs[0][j]
        _cloud_panel(ax, raw[idx], dims, raw_c, L["fig_raw"] if j == 0 else None, "m", L["fig_raw"])
        if have_model:
            x, y = _ellipse_outline(np.asarray(offset_ut, float), a_mat, float(field_ut), dims)
            ax.plot(x, y, color=TRUTH_COLOUR, linewidth=1.0, label=L["fig_ellipsoid"] if j == 0 else None)
        if cal is not None:
            ax2 = axs[1][j]
            lab = L["fig_calibrated"] if j == 0 else None
            _cloud_panel(ax2, cal[idx], dims, cal_c, lab, "M", L["fig_calibrated"])
            if field_ut is not None and np.isfinite(field_ut):
                th = np.linspace(0, 2 * np.pi, 181)
                ax2.plot(
                    field_ut * np.cos(th),
                    field_ut * np.sin(th),
                    color=TRUTH_COLOUR,
                    linestyle=TRUTH_STYLE,
                    linewidth=1.0,
                    label=L["fig_sphere"].format(b=I.number(field_ut, 1, lang)) if j == 0 else None,
                )
    _figure_legend(fig, [r[0] for r in axs], max_cols=None)
    return fig


def rom_figure(
    t_s: np.ndarray,
    angle_deg: np.ndarray,
    rom: Sequence[AxisRange],
    repetitions: RepetitionResult | None = None,
    *,
    peak_deg: np.ndarray | None = None,
    lang: str = "en",
) -> Figure:
    """Range of motion: per-axis min–max bars, and the main axis vs time with the repetitions marked.

    Parameters
    ----------
    t_s : (N,) float
    angle_deg : (N,) float
        The main movement axis, degrees (unwrapped).
    rom : sequence of AxisRange
    repetitions : RepetitionResult, optional
    peak_deg : (K,) float, optional
        The angle at each repetition's peak (:func:`peak_angles`) when ``t_s`` and ``angle_deg`` are a
        reduced series (default: taken from them).
    lang : {"en", "tr"}
    """
    L = _Words(lang)
    fig, (ax0, ax1) = _rom_layout(lang)
    hatches = ("", "//", "..")
    for k, r in enumerate(rom):
        ax0.bar(
            k,
            r.range_deg,
            bottom=r.min_deg,
            color=SERIES_COLOURS[k % len(SERIES_COLOURS)],
            alpha=0.75,
            width=0.6,
            hatch=hatches[k % len(hatches)],
        )
        ax0.text(k, r.max_deg, f"{I.number(r.range_deg, 1, lang)}°", ha="center", va="bottom")
    ax0.xticks_fixed = (list(range(len(rom))), [L.get(r.axis, r.axis) for r in rom])
    ax0.ylabel = L["fig_rom_y"]
    ax0.title = L["fig_rom_title"]
    ax0.grid_axes = "y"
    ax0.ymargin = 0.12
    tt, yy = envelope(t_s, angle_deg, max_buckets=columns_of(ax1))
    ax1.plot(tt, yy, linewidth=1.0, **series_style(0))
    if repetitions is not None and repetitions.count:
        pk = np.array([r.peak_s for r in repetitions.repetitions])
        ax1.plot(
            pk,
            peak_angles(t_s, angle_deg, repetitions) if peak_deg is None else np.asarray(peak_deg, float),
            color=PALETTE["vermillion"],
            marker="v" if repetitions.direction < 0 else "^",
            markersize=5,
            linestyle="none",
            label=L["fig_reps"].format(n=repetitions.count),
        )
        ax1.legend_loc = "best"
    ax1.xlabel = L["fig_time_s"]
    axis = L.get(repetitions.axis, repetitions.axis) if repetitions else L["fig_angle"]
    ax1.ylabel = f"{axis} (°)"
    ax1.title = L["fig_main_axis"]
    ax1.grid_axes = "xy"
    return fig


def peak_angles(
    t_s: np.ndarray | None,
    angle_deg: np.ndarray,
    repetitions: RepetitionResult,
    *,
    time_ns: np.ndarray | None = None,
) -> np.ndarray:
    """The angle (degrees) at the first sample at or after each repetition's peak time (K,); the
    times ``t_s`` (N,) s, or None with ``time_ns`` (the recording's: its seconds counted block by
    block, the same samples found).
    """
    times = _Seconds(t_s, time_ns)
    a = np.asarray(angle_deg, dtype=float)
    pk = np.array([r.peak_s for r in repetitions.repetitions])
    ii = np.clip(times.searchsorted(pk), 0, times.n - 1)
    return a[ii]


def error_figure(
    t_s: np.ndarray, errors: Mapping[str, Mapping[str, np.ndarray]], *, lang: str = "en"
) -> Figure:
    """Error against truth vs time: total, heading and inclination (degrees) per filter.

    Parameters
    ----------
    t_s : (N,) float
    errors : mapping filter → mapping {"total", "heading", "inclination"} → (N,) degrees
    lang : {"en", "tr"}
    """
    L = _Words(lang)
    quantities = ("total", "heading", "inclination")
    fig, axs = _errors_layout(lang)
    names = list(errors)
    for ax, q in zip(axs, quantities, strict=True):
        dec = envelope(
            t_s, *[np.asarray(errors[n][q], dtype=float) for n in names], max_buckets=columns_of(ax)
        )
        for k, name in enumerate(names):
            ax.plot(
                dec[0],
                dec[1 + k],
                linewidth=0.9,
                label=safe_label(name) if q == "total" else None,
                **series_style(k),
            )
        ax.ylabel = _deg(L, q)
        ax.grid_axes = "xy"
    axs[-1].xlabel = L["fig_time_s"]
    _figure_legend(fig, axs)
    return fig


# --------------------------------------------------------------------------------------------------
# matplotlib figures of other modules (joint angles, segments): imported only when used
# --------------------------------------------------------------------------------------------------


def _new(height_in: float):
    """A matplotlib figure of the report's width (fixed margins; for the builders that still use
    matplotlib).
    """
    from matplotlib.figure import Figure as MplFigure

    return MplFigure(figsize=(FIGURE_WIDTH_IN, height_in), dpi=100)


_COMMENT = re.compile(r"<!--.*?-->", re.S)


def figure_svg(fig: Any) -> str:
    """The figure as an SVG fragment to inline in HTML: no XML prolog/doctype, no comments, no date,
    no creator URL, text as paths. A :class:`~omotion.reports.svgplot.Figure` writes itself; a
    matplotlib figure goes through matplotlib's SVG writer.
    """
    if isinstance(fig, Figure):
        return fig.svg()
    import matplotlib

    buf = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "path", "svg.hashsalt": "omotion"}):
        fig.savefig(buf, format="svg", dpi=SVG_DPI, metadata={"Date": None, "Creator": None})
    s = buf.getvalue()
    s = s[s.find("<svg") :]
    s = _COMMENT.sub("", s)
    s = re.sub(r"<metadata>.*?</metadata>", "", s, flags=re.S)
    return s
