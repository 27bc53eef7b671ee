"""The study report's figure: one subject's range of motion across sessions (a pure figure builder).

:func:`rom_trend_figure` takes numbers and labels already chosen by :mod:`omotion.reports.study` (which
owns the model) and returns a :class:`~omotion.reports.svgplot.Figure` (the session report's own SVG
canvas: no matplotlib, whose import and SVG writer were ~2 CPU-s of a study's tail, docs/decisions.md
"Two jobs at 1.8× (issue 15 item 4, session 7)"); it computes nothing and reads no file. The figure is
turned into SVG by :func:`omotion.reports.figures.figure_svg`, once, and the same SVG goes into
``study.html`` and ``study.pdf``.

Colours are the Okabe–Ito colour-blind-safe set, each line also with its own line style and marker, so
the angles stay apart in grey print and for colour-blind readers.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping, Sequence

from .figures import FONT_PT, PALETTE, SERIES_COLOURS, SERIES_STYLES, SVG_DPI, TITLE_PT, safe_label
from .svgplot import Figure

#: The report's palette (:data:`omotion.reports.figures.PALETTE`, Okabe–Ito): its four series colours
#: first, then orange, sky blue and black (yellow left out: too light on white).
TREND_COLOURS = (*SERIES_COLOURS, PALETTE["orange"], PALETTE["sky_blue"], PALETTE["black"])
#: The report's series line styles.
TREND_STYLES = SERIES_STYLES
TREND_MARKERS = ("o", "s", "^", "D", "v", "P", "X")
#: The time axis's origin: sessions are placed at their day number from it (matplotlib's date axis
#: origin, so the positions are the ones its ``date2num`` gave).
_EPOCH = _dt.datetime(1970, 1, 1)


def _utc_naive(d: _dt.datetime) -> _dt.datetime:
    """An aware time as naive UTC (the one time axis of a subject whose sessions may carry several
    offsets); a naive one as it is.
    """
    if d.utcoffset() is None:
        return d
    return d.astimezone(_dt.UTC).replace(tzinfo=None)


def rom_trend_figure(
    tick_labels: Sequence[str],
    series: Mapping[str, Sequence[float]],
    *,
    dates: Sequence[_dt.datetime] | None,
    xlabel: str,
    ylabel: str,
    decimal_comma: bool = False,
    name: str = "trend",
) -> Figure:
    """Range of motion per angle across one subject's sessions.

    Parameters
    ----------
    tick_labels : sequence of str, length S
        The label of each session on the x axis (its date for the locale, or its name), in session order.
    series : mapping angle name → sequence of S floats
        Range of motion in degrees of each angle in each session (NaN: not measured in that session).
    dates : sequence of S datetimes, optional
        The sessions' start times: the x axis is then a time axis (the gaps between sessions drawn to
        scale). None: the sessions evenly spaced in the given order.
    xlabel, ylabel : str
        Axis titles (already in the report's language).
    decimal_comma : bool
        The y axis's numbers with a decimal comma (Turkish).
    name : str
        Prefix of the figure's SVG ids (unique in the page: one per subject).
    """
    n = len(tick_labels)
    if any(len(v) != n for v in series.values()) or (dates is not None and len(dates) != n):
        raise ValueError("rom_trend_figure: every series and the dates need one value per session")
    fig = Figure(
        7.0,
        2.9,
        name=name,
        lang="tr" if decimal_comma else "en",
        font_pt=FONT_PT,
        title_pt=TITLE_PT,
        dpi=SVG_DPI,
    )
    ax = fig.add_axes((0.09, 0.3, 0.71, 0.65))
    if dates is not None:
        x = [(_utc_naive(d) - _EPOCH).total_seconds() / 86400.0 for d in dates]
    else:
        x = [float(i) for i in range(n)]
    for k, (angle, values) in enumerate(series.items()):
        pts = [(xi, float(v)) for xi, v in zip(x, values, strict=True) if math.isfinite(float(v))]
        ax.plot(
            [p[0] for p in pts],
            [p[1] for p in pts],
            color=TREND_COLOURS[k % len(TREND_COLOURS)],
            linestyle=TREND_STYLES[k % len(TREND_STYLES)],
            marker=TREND_MARKERS[k % len(TREND_MARKERS)],
            markersize=5,
            linewidth=1.6,
            label=safe_label(angle, 24),
            with_line=True,
        )
    # one tick per session; sessions of the same day share their label (drawn once)
    shown = [lab if i == 0 or lab != tick_labels[i - 1] else "" for i, lab in enumerate(tick_labels)]
    ax.xticks_fixed = (x, [safe_label(s, 24) for s in shown])
    ax.xtick_rotation = 30.0
    if n:
        lo, hi = min(x), max(x)
        pad = max((hi - lo) * 0.06, 0.5)
        ax.xlim = (lo - pad, hi + pad)
    ax.xlabel, ax.ylabel = xlabel, ylabel
    ax.nbins = (6, 5)
    ax.grid_axes = "xy"
    if series:
        ax.legend_loc = "outside right"
    return fig
