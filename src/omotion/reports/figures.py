"""Report figures: pure functions returning :class:`matplotlib.figure.Figure` (no pyplot, no global
state: figures are created with ``Figure()`` and rendered by the Agg/SVG/PDF canvases directly).

Angles in degrees, time in seconds since the first sample, magnetic field in µT. Long sessions are
decimated for plotting with a min/max envelope per time bucket (:func:`envelope`), so a 1-hour session
plots as fast as a 1-minute one and spikes are not lost (a naive stride would drop them).

Text drawn in figures is never taken from an input file unchecked: labels pass through
:func:`safe_label`. SVG output (:func:`figure_svg`) has its XML comments removed, text as paths (no
fonts needed), no date and no creator URL, so it can be inlined into a self-contained page.
"""

from __future__ import annotations

import io
import re
from collections.abc import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from ._text import shorten
from .analysis import AXES, AxisRange, FlagSummary, RepetitionResult

#: Most buckets a time series is reduced to for plotting (each bucket → its min and max).
MAX_BUCKETS = 700
#: Most points of a magnetometer cloud drawn (rasterised inside the SVG: thousands of vector dots would
#: make the page heavy without showing more).
MAX_CLOUD_POINTS = 4000

_FLAG_COLOURS = {
    "gap": "#7f7f7f",
    "saturation": "#d62728",
    "skipped_rows": "#9467bd",
    "repaired_rows": "#8c564b",
    "mag_disturbed": "#ff7f0e",
    "acc_rejected": "#17becf",
}
_FILTER_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22")


def safe_label(text: object, max_len: int = 60) -> str:
    """A label safe to draw: letters, digits, space and ``._-+()/:,#°σ±`` only, at most ``max_len``
    characters, a longer one cut with "…" (the full text is in the page's tables).
    """
    s = re.sub(r"[^\w .\-+()/:,#°σ±]", "_", str(text), flags=re.UNICODE)
    return shorten(s, max_len)


def envelope(t: np.ndarray, *ys: np.ndarray, max_buckets: int = MAX_BUCKETS):
    """Min/max envelope decimation for plotting.

    Parameters
    ----------
    t : (N,) float
        Time, increasing.
    *ys : (N,) float
        Series on the same time base (NaN allowed).
    max_buckets : int
        Series shorter than ``2 * max_buckets`` are returned unchanged.

    Returns
    -------
    t_out, *ys_out : (M,) float
        For each bucket two points (its first and last time) holding the bucket's min and max in the
        order they occur, so the drawn line covers every extreme of the original.
    """
    t = np.asarray(t, dtype=float)
    n = len(t)
    if n <= 2 * max_buckets:
        return (t, *[np.asarray(y, dtype=float) for y in ys])
    edges = np.linspace(0, n, max_buckets + 1).astype(int)
    starts = edges[:-1]
    sizes = np.diff(edges)
    t_out = np.column_stack([t[starts], t[edges[1:] - 1]]).ravel()
    pos = np.arange(n)
    outs = []
    for y in ys:
        # non-finite samples (NaN, ±inf) are ignored, as in :func:`envelope_reference`
        y = np.asarray(y, dtype=float)
        lo = np.fmin.reduceat(y, starts)  # NaN only for a bucket with no finite sample
        hi = np.fmax.reduceat(y, starts)
        if np.isinf(lo).any() or np.isinf(hi).any():  # an infinite sample shows in its bucket's min/max
            y = np.where(np.isfinite(y), y, np.nan)
            lo = np.fmin.reduceat(y, starts)
            hi = np.fmax.reduceat(y, starts)
        # first occurrence of each bucket's min and max (NaN never compares equal: all-NaN → n)
        imin = np.minimum.reduceat(np.where(y == np.repeat(lo, sizes), pos, n), starts)
        imax = np.minimum.reduceat(np.where(y == np.repeat(hi, sizes), pos, n), starts)
        first_is_min = imin <= imax
        a = np.where(first_is_min, lo, hi)
        b = np.where(first_is_min, hi, lo)
        outs.append(np.column_stack([a, b]).ravel())
    return (t_out, *outs)


def envelope_reference(t: np.ndarray, *ys: np.ndarray, max_buckets: int = MAX_BUCKETS):
    """Slow reference of :func:`envelope` (a padded (buckets, size) matrix and argmin/argmax); same
    parameters and result.
    """
    t = np.asarray(t, dtype=float)
    n = len(t)
    if n <= 2 * max_buckets:
        return (t, *[np.asarray(y, dtype=float) for y in ys])
    edges = np.linspace(0, n, max_buckets + 1).astype(int)
    size = int(np.max(np.diff(edges)))
    # pad into a (buckets, size) matrix; reduceat would not handle NaN
    idx = edges[:-1, None] + np.arange(size)[None, :]
    valid = idx < edges[1:, None]
    idx = np.minimum(idx, n - 1)
    t0 = t[edges[:-1]]
    t1 = t[np.maximum(edges[1:] - 1, edges[:-1])]
    t_out = np.column_stack([t0, t1]).ravel()
    outs = []
    for y in ys:
        y = np.asarray(y, dtype=float)
        m = np.where(valid, y[idx], np.nan)
        allnan = ~np.isfinite(m).any(axis=1)
        mf = np.where(np.isfinite(m), m, np.inf)
        imin = np.argmin(mf, axis=1)
        imax = np.argmax(np.where(np.isfinite(m), m, -np.inf), axis=1)
        lo = m[np.arange(len(m)), imin]
        hi = m[np.arange(len(m)), imax]
        first_is_min = imin <= imax
        a = np.where(first_is_min, lo, hi)
        b = np.where(first_is_min, hi, lo)
        a[allnan] = np.nan
        b[allnan] = np.nan
        outs.append(np.column_stack([a, b]).ravel())
    return (t_out, *outs)


def _mask_envelope(t: np.ndarray, mask: np.ndarray, max_buckets: int = MAX_BUCKETS):
    """A boolean mask reduced like :func:`envelope`: a bucket is True if any sample in it is."""
    t = np.asarray(t, dtype=float)
    m = np.asarray(mask, dtype=float)
    t_out, m_out = envelope(t, m, max_buckets=max_buckets)
    if len(t_out) == len(t):
        return t_out, m_out > 0.5
    # envelope gives (first, last) per bucket with (min, max) or (max, min): any True → max is 1
    m2 = m_out.reshape(-1, 2).max(axis=1) > 0.5
    return t_out, np.repeat(m2, 2)


def _shade_flags(
    ax, t: np.ndarray, flag_masks: Mapping[str, np.ndarray], spans: Sequence[FlagSummary], labelled: set[str]
) -> None:
    trans = ax.get_xaxis_transform()
    for name, mask in flag_masks.items():
        if not np.any(mask):
            continue
        tt, mm = _mask_envelope(t, mask)
        lab = None if name in labelled else safe_label(name.replace("_", " "))
        labelled.add(name)
        ax.fill_between(
            tt,
            0,
            1,
            where=mm,
            transform=trans,
            color=_FLAG_COLOURS.get(name, "#bbbbbb"),
            alpha=0.18,
            linewidth=0,
            label=lab,
            step="post",
        )
    for f in spans:
        if not f.spans_s or f.name in flag_masks:
            continue
        lab = None if f.name in labelled else safe_label(f.label)
        labelled.add(f.name)
        for k, (a, b) in enumerate(f.spans_s[:500]):
            ax.axvspan(
                a,
                max(b, a + 1e-3),
                color=_FLAG_COLOURS.get(f.name, "#bbbbbb"),
                alpha=0.3,
                linewidth=0,
                label=lab if k == 0 else None,
            )


def _new(figsize: tuple[float, float]) -> Figure:
    # fixed margins: a constrained layout would double the rendering time of every figure
    return Figure(figsize=figsize, dpi=100)


def _time_rows(fig: Figure, *, top: float, bottom: float):
    """Three stacked panels on one shared time axis (roll/pitch/yaw or the error measures)."""
    return fig.subplots(
        3,
        1,
        sharex=True,
        gridspec_kw={"left": 0.09, "right": 0.985, "top": top, "bottom": bottom, "hspace": 0.12},
    )


def _no_heading_note(ax) -> None:
    """Say on the yaw panel that there is no heading (drawn instead of a yaw line)."""
    ax.text(
        0.5,
        0.5,
        "no heading (no magnetometer)",
        transform=ax.transAxes,
        ha="center",
        va="center",
        color="#666666",
    )


def _figure_legend(fig: Figure, axes, max_cols: int | None = 6) -> None:
    """One legend above the panels with the labelled artists of every panel in ``axes`` (if any);
    at most ``max_cols`` columns (None: all in one row).
    """
    handles, labels = [], []
    for ax in axes:
        h, lab = ax.get_legend_handles_labels()
        handles += h
        labels += lab
    if handles:
        ncols = len(handles) if max_cols is None else min(max_cols, len(handles))
        fig.legend(handles, labels, loc="upper center", ncols=ncols, fontsize=8, frameon=False)


def orientation_figure(
    t_s: np.ndarray,
    euler_deg: np.ndarray,
    *,
    sigma_deg: np.ndarray | None = None,
    truth_deg: np.ndarray | None = None,
    flag_masks: Mapping[str, np.ndarray] | None = None,
    flag_spans: Sequence[FlagSummary] = (),
    filter_name: str = "paper",
    heading_available: bool = True,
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
    truth_deg : (N, 3) float, optional
        Truth angles, degrees (dashed).
    flag_masks : mapping name → (N,) bool, optional
        Per-sample flags, shaded.
    flag_spans : sequence of FlagSummary
        Flags known as spans only (gaps, saturation), shaded.
    """
    fig = _new((10, 6.6))
    axs = _time_rows(fig, top=0.9, bottom=0.08)
    labelled: set[str] = set()
    e = np.asarray(euler_deg, dtype=float)
    for i, (ax, name) in enumerate(zip(axs, AXES, strict=True)):
        series = [e[:, i]]
        if sigma_deg is not None:
            s = np.asarray(sigma_deg, dtype=float)[:, i]
            series += [e[:, i] - 2 * s, e[:, i] + 2 * s]
        if truth_deg is not None:
            series.append(np.asarray(truth_deg, dtype=float)[:, i])
        dec = envelope(t_s, *series)
        tt = dec[0]
        if name == "yaw" and not heading_available:
            _no_heading_note(ax)
        else:
            if sigma_deg is not None:
                ax.fill_between(
                    tt,
                    dec[2],
                    dec[3],
                    color="#1f77b4",
                    alpha=0.25,
                    linewidth=0,
                    label="±2σ" if i == 0 else None,
                )
            ax.plot(
                tt, dec[1], color="#1f77b4", linewidth=0.9, label=safe_label(filter_name) if i == 0 else None
            )
            if truth_deg is not None:
                ax.plot(
                    tt,
                    dec[-1],
                    color="black",
                    linewidth=0.8,
                    linestyle="--",
                    label="truth" if i == 0 else None,
                )
        _shade_flags(ax, np.asarray(t_s, float), flag_masks or {}, flag_spans, labelled)
        ax.set_ylabel(f"{name} (°)")
        ax.grid(True, alpha=0.3)
    axs[-1].set_xlabel("time (s)")
    _figure_legend(fig, axs)
    return fig


def comparison_figure(
    t_s: np.ndarray,
    eulers: Mapping[str, np.ndarray],
    *,
    truth_deg: np.ndarray | None = None,
    heading_available: bool = True,
) -> Figure:
    """Several filters' roll, pitch, yaw on one time axis (ours beside the reference: the paper's Fig. 8).

    Parameters
    ----------
    t_s : (N,) float
    eulers : mapping filter name → (N, 3) float degrees
        The first one is drawn on top.
    truth_deg : (N, 3) float, optional
    """
    fig = _new((10, 6.2))
    axs = _time_rows(fig, top=0.93, bottom=0.08)
    names = list(eulers)
    for i, (ax, axis) in enumerate(zip(axs, AXES, strict=True)):
        for k, name in enumerate(names):
            e = np.asarray(eulers[name], dtype=float)
            tt, yy = envelope(t_s, e[:, i])
            ax.plot(
                tt,
                yy,
                color=_FILTER_COLOURS[k % len(_FILTER_COLOURS)],
                linewidth=0.9,
                label=safe_label(name) if i == 0 else None,
                zorder=3 + len(names) - k,
            )
        if truth_deg is not None:
            tt, yy = envelope(t_s, np.asarray(truth_deg, dtype=float)[:, i])
            ax.plot(tt, yy, color="black", linestyle="--", linewidth=0.8, label="truth" if i == 0 else None)
        if axis == "yaw" and not heading_available:
            _no_heading_note(ax)
        ax.set_ylabel(f"{axis} (°)")
        ax.grid(True, alpha=0.3)
    axs[-1].set_xlabel("time (s)")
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
    ax, pts: np.ndarray, dims: tuple[int, int], color: str, label: str | None, axis_prefix: str, title: str
) -> None:
    """One 2-D projection of a field cloud: ``pts`` (K, 3) µT drawn on the ``dims`` plane."""
    names = "xyz"
    ax.scatter(
        pts[:, dims[0]],
        pts[:, dims[1]],
        s=2,
        color=color,
        alpha=0.4,
        linewidths=0,
        label=label,
        rasterized=True,
    )
    ax.set_xlabel(f"{axis_prefix}{names[dims[0]]} (µT)")
    ax.set_ylabel(f"{axis_prefix}{names[dims[1]]} (µT)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{title} {names[dims[0]]}-{names[dims[1]]}", fontsize=9)


def mag_cloud_figure(
    raw_ut: np.ndarray,
    calibrated_ut: np.ndarray | None = None,
    *,
    offset_ut: np.ndarray | None = None,
    fitting: np.ndarray | None = None,
    field_ut: float | None = None,
    seed: int = 0,
    calibrate: bool = False,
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
    """
    raw = np.asarray(raw_ut, dtype=float)
    ok = np.isfinite(raw).all(axis=1)
    idx = np.flatnonzero(ok)
    if len(idx) > MAX_CLOUD_POINTS:
        idx = np.sort(np.random.default_rng(seed).choice(idx, MAX_CLOUD_POINTS, replace=False))
    if calibrate and calibrated_ut is None and offset_ut is not None and fitting is not None:
        calibrated_ut = np.full_like(raw, np.nan)
        calibrated_ut[idx] = (raw[idx] - np.asarray(offset_ut, float)) @ np.asarray(fitting, float).T
    rows = 2 if calibrated_ut is not None else 1
    fig = _new((10, 3.4 * rows))
    axs = np.atleast_2d(
        fig.subplots(
            rows,
            3,
            gridspec_kw={
                "left": 0.07,
                "right": 0.985,
                "top": 0.9,
                "bottom": 0.08,
                "wspace": 0.3,
                "hspace": 0.32,
            },
        )
    )
    dims_list = ((0, 1), (0, 2), (1, 2))
    have_model = (
        offset_ut is not None and fitting is not None and field_ut is not None and np.isfinite(field_ut)
    )
    a_mat = np.linalg.inv(np.asarray(fitting, dtype=float)) if have_model else None
    cal = np.asarray(calibrated_ut, dtype=float) if calibrated_ut is not None else None
    for j, dims in enumerate(dims_list):
        ax = axs[0, j]
        _cloud_panel(ax, raw[idx], dims, "#d62728", "raw" if j == 0 else None, "m", "raw")
        if have_model:
            x, y = _ellipse_outline(np.asarray(offset_ut, float), a_mat, float(field_ut), dims)
            ax.plot(x, y, color="black", linewidth=1.0, label="fitted ellipsoid" if j == 0 else None)
        if cal is not None:
            ax2 = axs[1, j]
            _cloud_panel(ax2, cal[idx], dims, "#1f77b4", "calibrated" if j == 0 else None, "M", "calibrated")
            if field_ut is not None and np.isfinite(field_ut):
                th = np.linspace(0, 2 * np.pi, 181)
                ax2.plot(
                    field_ut * np.cos(th),
                    field_ut * np.sin(th),
                    color="black",
                    linewidth=1.0,
                    label=f"sphere B = {field_ut:.1f} µT" if j == 0 else None,
                )
    _figure_legend(fig, axs[:, 0], max_cols=None)
    return fig


def rom_figure(
    t_s: np.ndarray,
    angle_deg: np.ndarray,
    rom: Sequence[AxisRange],
    repetitions: RepetitionResult | None = None,
) -> Figure:
    """Range of motion: per-axis min–max bars, and the main axis vs time with the repetitions marked.

    Parameters
    ----------
    t_s : (N,) float
    angle_deg : (N,) float
        The main movement axis, degrees (unwrapped).
    rom : sequence of AxisRange
    repetitions : RepetitionResult, optional
    """
    fig = _new((10, 3.4))
    ax0, ax1 = fig.subplots(
        1,
        2,
        width_ratios=[1, 3],
        gridspec_kw={"left": 0.07, "right": 0.985, "top": 0.9, "bottom": 0.15, "wspace": 0.2},
    )
    for k, r in enumerate(rom):
        ax0.bar(k, r.range_deg, bottom=r.min_deg, color=_FILTER_COLOURS[k], alpha=0.7, width=0.6)
        ax0.text(k, r.max_deg, f"{r.range_deg:.1f}°", ha="center", va="bottom", fontsize=8)
    ax0.set_xticks(range(len(rom)), [r.axis for r in rom])
    ax0.set_ylabel("angle (°): min to max")
    ax0.set_title("range of motion", fontsize=9)
    ax0.grid(True, axis="y", alpha=0.3)
    tt, yy = envelope(t_s, angle_deg)
    ax1.plot(tt, yy, color="#1f77b4", linewidth=0.9)
    if repetitions is not None and repetitions.count:
        t = np.asarray(t_s, dtype=float)
        a = np.asarray(angle_deg, dtype=float)
        pk = np.array([r.peak_s for r in repetitions.repetitions])
        ii = np.clip(np.searchsorted(t, pk), 0, len(t) - 1)
        ax1.plot(
            pk,
            a[ii],
            "v" if repetitions.direction < 0 else "^",
            color="#d62728",
            markersize=5,
            label=f"{repetitions.count} repetitions",
        )
        ax1.legend(fontsize=8, loc="best")
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel(f"{repetitions.axis if repetitions else 'angle'} (°)")
    ax1.set_title("main movement axis", fontsize=9)
    ax1.grid(True, alpha=0.3)
    return fig


def error_figure(t_s: np.ndarray, errors: Mapping[str, Mapping[str, np.ndarray]]) -> Figure:
    """Error against truth vs time: total, heading and inclination (degrees) per filter.

    Parameters
    ----------
    t_s : (N,) float
    errors : mapping filter → mapping {"total", "heading", "inclination"} → (N,) degrees
    """
    fig = _new((10, 5.4))
    axs = _time_rows(fig, top=0.92, bottom=0.09)
    for k, (name, errs) in enumerate(errors.items()):
        for ax, q in zip(axs, ("total", "heading", "inclination"), strict=True):
            tt, yy = envelope(t_s, np.asarray(errs[q], dtype=float))
            ax.plot(
                tt,
                yy,
                color=_FILTER_COLOURS[k % len(_FILTER_COLOURS)],
                linewidth=0.8,
                label=safe_label(name) if q == "total" else None,
            )
    for ax, q in zip(axs, ("total", "heading", "inclination"), strict=True):
        ax.set_ylabel(f"{q} (°)")
        ax.grid(True, alpha=0.3)
    axs[-1].set_xlabel("time (s)")
    _figure_legend(fig, axs)
    return fig


def trend_figure(series: Mapping[str, Sequence[tuple[str, float]]], *, ylabel: str = "range (°)") -> Figure:
    """Range of motion across sessions (a study's per-subject trend).

    Parameters
    ----------
    series : mapping axis → sequence of (session label, value in degrees), in session order
    """
    fig = _new((7, 3.0))
    ax = fig.subplots(gridspec_kw={"left": 0.1, "right": 0.98, "top": 0.95, "bottom": 0.3})
    labels: list[str] = []
    for pts in series.values():
        for lab, _ in pts:
            if lab not in labels:
                labels.append(lab)
    for k, (axis, pts) in enumerate(series.items()):
        x = [labels.index(lab) for lab, _ in pts]
        y = [v for _, v in pts]
        ax.plot(x, y, "o-", color=_FILTER_COLOURS[k % len(_FILTER_COLOURS)], label=safe_label(axis))
    ax.set_xticks(
        range(len(labels)), [safe_label(s, 24) for s in labels], rotation=30, ha="right", fontsize=8
    )
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend(fontsize=8)
    return fig


_COMMENT = re.compile(r"<!--.*?-->", re.S)


def figure_svg(fig: Figure) -> str:
    """The figure as an SVG fragment to inline in HTML: no XML prolog/doctype, no comments, no date,
    no creator URL, text as paths.
    """
    buf = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "path", "svg.hashsalt": "omotion"}):
        fig.savefig(buf, format="svg", dpi=120, metadata={"Date": None, "Creator": None})
    s = buf.getvalue()
    s = s[s.find("<svg") :]
    s = _COMMENT.sub("", s)
    s = re.sub(r"<metadata>.*?</metadata>", "", s, flags=re.S)
    return s
