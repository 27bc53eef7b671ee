"""The study report's figure: one subject's range of motion across sessions (a pure figure builder).

:func:`rom_trend_figure` takes numbers and labels already chosen by :mod:`omotion.reports.study` (which
owns the model) and returns a matplotlib :class:`~matplotlib.figure.Figure`; it computes nothing and
reads no file. The figure is turned into SVG by :func:`omotion.reports.figures.figure_svg`, once, and the
same SVG goes into ``study.html`` and ``study.pdf``.

Colours are the Okabe–Ito colour-blind-safe set, each line also with its own line style and marker, so
the angles stay apart in grey print and for colour-blind readers.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping, Sequence

from matplotlib.figure import Figure

from .figures import MIN_FONT_PT, PALETTE, SERIES_COLOURS, SERIES_STYLES, safe_label

#: The report's palette (:data:`omotion.reports.figures.PALETTE`, Okabe–Ito): its four series colours
#: first, then orange, sky blue and black (yellow left out: too light on white).
TREND_COLOURS = (*SERIES_COLOURS, PALETTE["orange"], PALETTE["sky_blue"], PALETTE["black"])
#: The report's series line styles.
TREND_STYLES = SERIES_STYLES
TREND_MARKERS = ("o", "s", "^", "D", "v", "P", "X")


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
    """
    n = len(tick_labels)
    if any(len(v) != n for v in series.values()) or (dates is not None and len(dates) != n):
        raise ValueError("rom_trend_figure: every series and the dates need one value per session")
    fig = Figure(figsize=(7.0, 2.9), dpi=100)
    ax = fig.subplots(gridspec_kw={"left": 0.09, "right": 0.8, "top": 0.95, "bottom": 0.3})
    if dates is not None:
        from matplotlib.dates import date2num

        x = [float(date2num(_utc_naive(d))) for d in dates]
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
        )
    # one tick per session; sessions of the same day share their label (drawn once)
    shown = [lab if i == 0 or lab != tick_labels[i - 1] else "" for i, lab in enumerate(tick_labels)]
    ax.set_xticks(x, [safe_label(s, 24) for s in shown], rotation=30, ha="right", fontsize=MIN_FONT_PT)
    if n:
        lo, hi = min(x), max(x)
        pad = max((hi - lo) * 0.06, 0.5)
        ax.set_xlim(lo - pad, hi + pad)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    ax.tick_params(axis="y", labelsize=MIN_FONT_PT)
    if decimal_comma:
        from matplotlib.ticker import FuncFormatter

        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"{v:g}".replace(".", ",")))
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend(fontsize=MIN_FONT_PT, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    return fig
