"""A small SVG plotting canvas for the report's figures: axes, ticks, lines, bands, shaded spans,
bars, markers, a rasterised scatter, legends and titles, written straight from numpy arrays.

The session report's five figures used matplotlib; building and writing them (and importing it) was
~3.5 s of CPU of a 1-hour report (docs/decisions.md "Report under 2 seconds"). They are simple line,
band and bar plots, so they are drawn here with the look matplotlib gave them (its default spine,
tick, grid and legend sizes; ``MaxNLocator`` ticks; 5 % data margins), in a few milliseconds each.

Units: the figure is ``width_in`` × ``height_in`` inches and the SVG's user unit is the point (1/72 in),
as matplotlib's SVG; font sizes and line widths are points. Text is drawn as glyph outlines (DejaVu
Sans, :mod:`._font`): the page needs no font. Records of what was drawn (:attr:`Axes.lines`,
:meth:`Figure.texts`) are kept for the tests.
"""

from __future__ import annotations

import base64
import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ._font import Font, load_font

PT_PER_IN = 72.0
#: matplotlib's defaults (rcParams) this canvas reproduces, points.
SPINE_WIDTH = 0.8
TICK_LENGTH = 3.5
TICK_PAD = 3.5
LABEL_PAD = 4.0
TITLE_PAD = 6.0
GRID_COLOUR = "#b0b0b0"
GRID_WIDTH = 0.8
MARGIN = 0.05
UNICODE_MINUS = "\u2212"
#: Glyph metrics used to place text (fractions of the font size, DejaVu Sans): digit/cap height and
#: descent.
CAP = 0.73
DESCENT = 0.24


@dataclass
class Line:
    """A drawn line (or markers): data ``x``, ``y`` and its style, points."""

    x: np.ndarray
    y: np.ndarray
    color: str
    linestyle: object = "solid"
    linewidth: float = 1.0
    label: str | None = None
    zorder: float = 2.0
    marker: str | None = None
    markersize: float = 6.0
    #: with a ``marker``: the line is drawn too, the markers on it (else the markers alone)
    with_line: bool = False

    def get_xdata(self) -> np.ndarray:
        return self.x

    def get_linestyle(self) -> object:
        return self.linestyle

    def get_color(self) -> str:
        return self.color


@dataclass
class Text:
    """A drawn text: ``x``, ``y`` in points from the figure's top left, its font size in points."""

    text: str
    x: float
    y: float
    size: float
    ha: str = "left"
    va: str = "baseline"
    color: str = "#000000"
    rotation: float = 0.0

    def get_text(self) -> str:
        return self.text

    def get_fontsize(self) -> float:
        return self.size


def _dash_array(style: object, lw: float) -> str | None:
    """SVG stroke-dasharray of a matplotlib line style, scaled by the line width as matplotlib does."""
    if style in (None, "solid", "-"):
        return None
    named = {"dashed": (3.7, 1.6), "--": (3.7, 1.6), "dotted": (1.0, 1.65), ":": (1.0, 1.65)}
    if isinstance(style, str):
        seq = named.get(style, (3.7, 1.6))
    else:
        seq = style[1]
    return " ".join(f"{v * lw:.2f}" for v in seq)


def _marker_path(marker: str, r: float) -> str:
    """SVG path (relative, from the marker's centre) of a matplotlib marker of size ``2 r`` points:
    ``o`` circle, ``s`` square, ``D`` diamond, ``^``/``v`` triangles, ``P`` filled plus, ``X`` filled x
    (matplotlib's shapes and sizes: a circle's diameter, a square's side, a triangle's height and
    width are the marker size; a diamond is that square turned 45°).
    """
    if marker == "o":
        return f"m{-r:.2f} 0a{r:.2f} {r:.2f} 0 1 0 {2 * r:.2f} 0a{r:.2f} {r:.2f} 0 1 0 {-2 * r:.2f} 0z"
    if marker == "s":
        return f"m{-r:.2f} {-r:.2f}h{2 * r:.2f}v{2 * r:.2f}h{-2 * r:.2f}z"
    if marker == "D":
        d = r * math.sqrt(2.0)
        return f"m0 {-d:.2f}l{d:.2f} {d:.2f}l{-d:.2f} {d:.2f}l{-d:.2f} {-d:.2f}z"
    if marker in ("P", "X"):
        a = r / 3.0  # half the arm's width: the arms are a third of the size wide
        pts = [
            (a, r),
            (a, a),
            (r, a),
            (r, -a),
            (a, -a),
            (a, -r),
            (-a, -r),
            (-a, -a),
            (-r, -a),
            (-r, a),
            (-a, a),
            (-a, r),
        ]
        if marker == "X":
            c = math.sqrt(0.5)
            pts = [(c * (x - y), c * (x + y)) for x, y in pts]
        return (
            "m"
            + "l".join(
                f"{x1 - x0:.2f} {y1 - y0:.2f}"
                for (x0, y0), (x1, y1) in zip([(0.0, 0.0), *pts[:-1]], pts, strict=True)
            )
            + "z"
        )
    if marker == "v":
        return f"m{-r:.2f} {-r:.2f}h{2 * r:.2f}l{-r:.2f} {2 * r:.2f}z"
    return f"m0 {-r:.2f}l{r:.2f} {2 * r:.2f}h{-2 * r:.2f}z"  # ^ (and any other: a triangle up)


def nice_ticks(
    vmin: float, vmax: float, nbins: int, steps: Sequence[float] = (1, 2, 2.5, 5, 10)
) -> np.ndarray:
    """Tick values inside [vmin, vmax]: matplotlib's ``MaxNLocator(nbins, steps)`` choice."""
    if not (math.isfinite(vmin) and math.isfinite(vmax)) or vmax <= vmin:
        return np.array([vmin]) if math.isfinite(vmin) else np.zeros(0)
    raw = (vmax - vmin) / nbins
    scale = 10.0 ** math.floor(math.log10(raw))
    st = np.asarray(steps, dtype=float) * scale
    ticks = np.zeros(0)
    for step in st[np.searchsorted(st, raw * (1 - 1e-10)) :]:
        best = (vmin // step) * step
        low = math.floor((vmin - best) / step + 1e-10)
        high = math.ceil((vmax - best) / step - 1e-10)
        ticks = np.arange(low, high + 1) * step + best
        if ((ticks <= vmax) & (ticks >= vmin)).sum() >= 2:
            break
    tol = 1e-10 * (vmax - vmin)
    return ticks[(ticks >= vmin - tol) & (ticks <= vmax + tol)]


def tick_labels(values: np.ndarray, lang: str = "en") -> list[str]:
    """Tick numbers as matplotlib's ``ScalarFormatter`` (no offset) writes them: the fewest decimals
    that show every tick exactly, a Unicode minus; a decimal comma in Turkish.
    """
    v = np.asarray(values, dtype=float)
    if not len(v):
        return []
    span = float(np.max(np.abs(v))) or 1.0
    dec = 0
    while dec < 8 and np.any(np.abs(np.round(v, dec) - v) > 1e-9 * max(span, 1e-300)):
        dec += 1
    out = []
    for x in v:
        s = f"{x:.{dec}f}"
        if float(s) == 0.0:
            s = s.lstrip("-")
        s = s.replace("-", UNICODE_MINUS)
        out.append(s.replace(".", ",") if lang == "tr" else s)
    return out


def _fmt_points(x: np.ndarray, y: np.ndarray) -> str:
    xy = np.empty(2 * len(x))
    xy[0::2], xy[1::2] = x, y
    return ("%.1f %.1f " * len(x)) % tuple(xy.tolist())  # 0.1 pt: a sixth of a pixel column


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the True runs of ``ok``."""
    if not len(ok):
        return []
    d = np.diff(np.concatenate(([0], ok.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def png_rgba(alpha: np.ndarray, colour: str) -> bytes:
    """A PNG of one colour with a per-pixel alpha (``alpha`` (H, W) in [0, 1])."""
    h, w = alpha.shape
    rgb = [int(colour[i : i + 2], 16) for i in (1, 3, 5)]
    px = np.empty((h, w, 4), dtype=np.uint8)
    px[..., 0], px[..., 1], px[..., 2] = rgb
    px[..., 3] = np.round(np.clip(alpha, 0.0, 1.0) * 255.0).astype(np.uint8)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), px.reshape(h, 4 * w)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


class Axes:
    """One plotting area at ``rect`` = (left, bottom, width, height) in figure fractions."""

    def __init__(self, fig: Figure, rect: tuple[float, float, float, float]) -> None:
        self.figure = fig
        self.rect = rect
        self.lines: list[Line] = []
        self._fills: list[tuple] = []  # (x, lo, hi, colour, alpha, zorder)
        self._vspans: list[tuple] = []  # (x0 array, x1 array, colour, alpha)
        self._bars: list[tuple] = []  # (x, bottom, height, width, colour, alpha, hatch)
        self._scatters: list[tuple] = []  # (x, y, colour, alpha, size_pt2)
        self._texts: list[tuple] = []  # (x, y, text, ha, va, colour, coords)
        self._legend_items: list[tuple] = []  # (kind, label, style dict)
        self.xlabel = self.ylabel = self.title = ""
        self.grid_axes = ""
        self.xlim: tuple[float, float] | None = None
        self.ylim: tuple[float, float] | None = None
        self.ymargin = MARGIN
        self.equal = False
        self.xticks_fixed: tuple[list[float], list[str]] | None = None
        self.sharex: Axes | None = None
        self.hide_xticklabels = False
        self.legend_loc: str | None = None  # "best", or "outside right" (beside the axes, no frame)
        self.nbins = (6, 4)
        #: x tick labels turned this many degrees counter-clockwise, their ends at the ticks
        self.xtick_rotation = 0.0

    # -- what is drawn
    def get_position(self):
        return _Box(*self.rect)

    def plot(
        self,
        x,
        y,
        *,
        color,
        linestyle="solid",
        linewidth=1.0,
        label=None,
        zorder=2.0,
        marker=None,
        markersize=6.0,
        with_line=False,
    ) -> Line:
        ln = Line(
            np.asarray(x, float),
            np.asarray(y, float),
            color,
            linestyle,
            linewidth,
            label,
            zorder,
            marker,
            markersize,
            with_line,
        )
        self.lines.append(ln)
        if label:
            kind = "marker" if marker and not with_line else "line"
            self._legend_items.append((kind, label, ln))
        return ln

    def fill_between(self, x, lo, hi, *, color, alpha, label=None, zorder=1.0) -> None:
        self._fills.append(
            (np.asarray(x, float), np.asarray(lo, float), np.asarray(hi, float), color, alpha, zorder)
        )
        if label:
            self._legend_items.append(("patch", label, (color, alpha)))

    def vspans(self, x0, x1, *, color, alpha, label=None) -> None:
        """Full-height shaded spans [x0, x1] (data x)."""
        x0, x1 = np.atleast_1d(np.asarray(x0, float)), np.atleast_1d(np.asarray(x1, float))
        if not len(x0):
            return
        self._vspans.append((x0, x1, color, alpha))
        if label:
            self._legend_items.append(("patch", label, (color, alpha)))

    def bar(self, x, height, *, bottom, width, color, alpha, hatch="") -> None:
        self._bars.append((float(x), float(bottom), float(height), float(width), color, alpha, hatch))

    def scatter(self, x, y, *, color, alpha, size_pt2=2.0, label=None) -> None:
        self._scatters.append((np.asarray(x, float), np.asarray(y, float), color, alpha, size_pt2))
        if label:
            self._legend_items.append(("dot", label, (color, alpha)))

    def text(self, x, y, s, *, ha="left", va="baseline", color="#000000", coords="data") -> None:
        self._texts.append((float(x), float(y), str(s), ha, va, color, coords))

    def legend_handles(self) -> list[tuple]:
        return list(self._legend_items)

    def get_lines(self) -> list[Line]:
        return list(self.lines)

    # -- limits
    def _data_limits(self, axis: int) -> tuple[float, float]:
        los, his = [], []

        def add(a):
            a = np.asarray(a, float)
            a = a[np.isfinite(a)]
            if len(a):
                los.append(float(a.min()))
                his.append(float(a.max()))

        for ln in self.lines:
            add(ln.x if axis == 0 else ln.y)
        for x, lo, hi, *_ in self._fills:
            if axis == 0:
                add(x)
            else:
                add(lo)
                add(hi)
        for x0, x1, *_ in self._vspans:
            if axis == 0:
                add(x0)
                add(x1)
        for x, b, h, w, *_ in self._bars:
            add([x - w / 2, x + w / 2] if axis == 0 else [b, b + h])
        for x, y, *_ in self._scatters:
            add(x if axis == 0 else y)
        if not los:
            return (0.0, 1.0)
        return min(los), max(his)

    @staticmethod
    def _expand(lo: float, hi: float, margin: float) -> tuple[float, float]:
        if hi - lo <= 1e-12 * max(abs(lo), abs(hi), 1e-300):
            if hi == 0:
                lo, hi = -0.05, 0.05
            else:
                lo, hi = lo - 0.05 * abs(lo), hi + 0.05 * abs(hi)
        d = hi - lo
        return lo - margin * d, hi + margin * d

    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(x limits, y limits) after autoscaling (shared x, equal aspect)."""
        if self.xlim is None:
            owner = self.sharex or self
            group = [a for a in self.figure.axes if (a.sharex or a) is owner]
            lims = [a._data_limits(0) for a in group]
            self.xlim = self._expand(min(v[0] for v in lims), max(v[1] for v in lims), MARGIN)
        if self.ylim is None:
            lo, hi = self._data_limits(1)
            y0, y1 = self._expand(lo, hi, self.ymargin)
            # a bar's base is a "sticky edge" (matplotlib): the margin does not reach past it
            bases = [b for _, b, *_ in self._bars]
            below, above = [b for b in bases if b <= lo], [b for b in bases if b >= hi]
            self.ylim = (max([y0, *below]), min([y1, *above]))
        if self.equal:
            x0, y0, w, h = self._box()
            sx = w / (self.xlim[1] - self.xlim[0])
            sy = h / (self.ylim[1] - self.ylim[0])
            if sx > sy:  # widen x so that one unit is as long on both axes
                c, half = sum(self.xlim) / 2, w / sy / 2
                self.xlim = (c - half, c + half)
            else:
                c, half = sum(self.ylim) / 2, h / sx / 2
                self.ylim = (c - half, c + half)
            self.equal = False
        return self.xlim, self.ylim

    def _box(self) -> tuple[float, float, float, float]:
        """(x, y of the top left corner, width, height) in points."""
        fw, fh = self.figure.size_pt
        l, b, w, h = self.rect
        return l * fw, (1 - b - h) * fh, w * fw, h * fh

    def ticks(self) -> tuple[np.ndarray, list[str], np.ndarray, list[str]]:
        (x0, x1), (y0, y1) = self.limits()
        lang = self.figure.lang
        if self.xticks_fixed is not None:
            xt = np.asarray(self.xticks_fixed[0], float)
            xl = list(self.xticks_fixed[1])
        else:
            xt = nice_ticks(x0, x1, self.nbins[0])
            xl = tick_labels(xt, lang)
        yt = nice_ticks(y0, y1, self.nbins[1])
        return xt, xl, yt, tick_labels(yt, lang)

    # -- drawing
    def _render(self, out: list[str], font: Font, uid: str, texts: list[Text]) -> None:
        (x0, x1), (y0, y1) = self.limits()
        bx, by, bw, bh = self._box()

        def X(v):
            return bx + (np.asarray(v, float) - x0) * (bw / (x1 - x0))

        def Y(v):
            return by + bh - (np.asarray(v, float) - y0) * (bh / (y1 - y0))

        clip = f"{uid}-clip"
        out.append(
            f'<clipPath id="{clip}"><rect x="{bx:.2f}" y="{by:.2f}" width="{bw:.2f}" '
            f'height="{bh:.2f}"/></clipPath>'
        )
        out.append(f'<rect x="{bx:.2f}" y="{by:.2f}" width="{bw:.2f}" height="{bh:.2f}" fill="#ffffff"/>')
        xt, xl, yt, yl = self.ticks()
        layers: list[tuple[float, int, str]] = []  # (zorder, order, svg)
        k = 0

        def layer(z: float, s: str) -> None:
            nonlocal k
            layers.append((z, k, s))
            k += 1

        for x0s, x1s, colour, alpha in self._vspans:
            d = "".join(
                f"M{a:.2f} {by:.2f}H{b:.2f}V{by + bh:.2f}H{a:.2f}Z"
                for a, b in zip(X(x0s), X(x1s), strict=True)
            )
            layer(1.0, f'<path d="{d}" fill="{colour}" fill-opacity="{alpha}"/>')
        for x, lo, hi, colour, alpha, z in self._fills:
            ok = np.isfinite(x) & np.isfinite(lo) & np.isfinite(hi)
            parts = []
            for a, b in _runs(ok):
                if b - a < 1:
                    continue
                xs = np.concatenate([X(x[a:b]), X(x[a:b][::-1])])
                ys = np.concatenate([Y(hi[a:b]), Y(lo[a:b][::-1])])
                parts.append("M" + _fmt_points(xs, ys) + "Z")
            if parts:
                layer(z, f'<path d="{"".join(parts)}" fill="{colour}" fill-opacity="{alpha}"/>')
        for x, b, h, w, colour, alpha, hatch in self._bars:
            rx0, rx1 = float(X(x - w / 2)), float(X(x + w / 2))
            ry0, ry1 = float(Y(b + h)), float(Y(b))
            rect = f'x="{rx0:.2f}" y="{ry0:.2f}" width="{rx1 - rx0:.2f}" height="{ry1 - ry0:.2f}"'
            s = f'<rect {rect} fill="{colour}" fill-opacity="{alpha}" stroke="#ffffff" stroke-width="1"/>'
            if hatch:
                s += f'<rect {rect} fill="url(#{self.figure.hatch_id(hatch)})"/>'
            layer(1.0, s)
        for x, y, colour, alpha, s2 in self._scatters:
            layer(1.0, self._raster(X(x), Y(y), colour, alpha, s2, (bx, by, bw, bh)))
        if self.grid_axes:
            g = []
            if "x" in self.grid_axes:
                g += [f"M{v:.2f} {by:.2f}V{by + bh:.2f}" for v in X(xt)]
            if "y" in self.grid_axes:
                g += [f"M{bx:.2f} {v:.2f}H{bx + bw:.2f}" for v in Y(yt)]
            layer(
                1.5,
                f'<path d="{"".join(g)}" fill="none" stroke="{GRID_COLOUR}" stroke-opacity="0.3" '
                f'stroke-width="{GRID_WIDTH}" stroke-linecap="square"/>',
            )
        for ln in self.lines:
            layer(ln.zorder, self._line_svg(ln, X, Y))
        out.append(f'<g clip-path="url(#{clip})">')
        out += [s for _, _, s in sorted(layers, key=lambda t: (t[0], t[1]))]
        out.append("</g>")
        # spines and ticks
        out.append(
            f'<rect x="{bx:.2f}" y="{by:.2f}" width="{bw:.2f}" height="{bh:.2f}" fill="none" '
            f'stroke="#000000" stroke-width="{SPINE_WIDTH}" stroke-linejoin="miter"/>'
        )
        tk = [f"M{v:.2f} {by + bh:.2f}v{TICK_LENGTH}" for v in X(xt)]
        tk += [f"M{bx:.2f} {v:.2f}h{-TICK_LENGTH}" for v in Y(yt)]
        out.append(f'<path d="{"".join(tk)}" stroke="#000000" stroke-width="{SPINE_WIDTH}"/>')
        fs = self.figure.font_pt
        below = (CAP + DESCENT) * fs  # the x tick labels' height under the tick labels' top
        if not self.hide_xticklabels and self.xtick_rotation:
            # matplotlib's default rotation mode: the rotated label's bounding box right-aligned at the
            # tick, its top at the pad; the baseline's end is then cap·cos θ lower, descent·sin θ left
            th = math.radians(self.xtick_rotation)
            top = by + bh + TICK_LENGTH + TICK_PAD
            for v, s in zip(X(xt), xl, strict=True):
                x = float(v) - DESCENT * fs * math.sin(th)
                texts.append(
                    Text(s, x, top + CAP * fs * math.cos(th), fs, "right", rotation=-self.xtick_rotation)
                )
                w = font.text_width(s) * fs / font.units_per_em
                below = max(below, w * math.sin(th) + (CAP + DESCENT) * fs * math.cos(th))
        elif not self.hide_xticklabels:
            for v, s in zip(X(xt), xl, strict=True):
                texts.append(Text(s, float(v), by + bh + TICK_LENGTH + TICK_PAD + CAP * fs, fs, "center"))
        widest = 0.0
        for v, s in zip(Y(yt), yl, strict=True):
            texts.append(Text(s, bx - TICK_LENGTH - TICK_PAD, float(v) + CAP * fs / 2, fs, "right"))
            widest = max(widest, font.text_width(s) * fs / font.units_per_em)
        if self.xlabel:
            y = by + bh + TICK_LENGTH + TICK_PAD + below + LABEL_PAD + CAP * fs
            texts.append(Text(self.xlabel, bx + bw / 2, y, fs, "center"))
        if self.ylabel:
            x = bx - TICK_LENGTH - TICK_PAD - widest - LABEL_PAD - DESCENT * fs
            texts.append(Text(self.ylabel, x, by + bh / 2, fs, "center", rotation=-90.0))
        if self.title:
            ts = self.figure.title_pt
            texts.append(Text(self.title, bx + bw / 2, by - TITLE_PAD - DESCENT * ts, ts, "center"))
        for x, y, s, ha, va, colour, coords in self._texts:
            px = bx + x * bw if coords == "axes" else float(X(x))
            py = by + bh - y * bh if coords == "axes" else float(Y(y))
            if va == "center":
                py += CAP * fs / 2
            elif va == "bottom":
                py -= DESCENT * fs
            texts.append(Text(s, px, py, fs, ha, color=colour))
        if self.legend_loc == "outside right" and self._legend_items:
            self.figure._legend_svg(
                out, texts, self._legend_items, 1, axes=self, X=X, Y=Y, handlelength=2.0, outside=True
            )
        elif self.legend_loc and self._legend_items:
            self.figure._legend_svg(out, texts, self._legend_items, None, axes=self, X=X, Y=Y)

    def _line_svg(self, ln: Line, X, Y) -> str:
        x, y = X(ln.x), Y(ln.y)
        ok = np.isfinite(x) & np.isfinite(y)
        markers = ""
        if ln.marker:
            shape = _marker_path(ln.marker, ln.markersize / 2)
            d = "".join(
                f"M{a:.2f} {b:.2f}{shape}" for a, b in zip(x[ok].tolist(), y[ok].tolist(), strict=True)
            )
            markers = (
                f'<path d="{d}" fill="{ln.color}" stroke="{ln.color}" stroke-width="1" '
                'stroke-linejoin="miter"/>'
            )
            if not ln.with_line:
                return markers
        parts = []
        for a, b in _runs(ok):
            if b - a >= 2:
                parts.append("M" + _fmt_points(x[a:b], y[a:b]))
        dash = _dash_array(ln.linestyle, ln.linewidth)
        extra = f' stroke-dasharray="{dash}"' if dash else ""
        return (
            f'<path d="{"".join(parts)}" fill="none" stroke="{ln.color}" stroke-width="{ln.linewidth}" '
            f'stroke-linecap="{"butt" if dash else "square"}" stroke-linejoin="round"{extra}/>' + markers
        )

    def _raster(self, px, py, colour, alpha, s2, box) -> str:
        """Scatter dots as one image (alpha composited per pixel as overlapping dots are)."""
        bx, by, bw, bh = box
        dpi = self.figure.dpi
        w, h = max(1, int(round(bw / PT_PER_IN * dpi))), max(1, int(round(bh / PT_PER_IN * dpi)))
        diameter = math.sqrt(s2) / PT_PER_IN * dpi  # marker size s is an area in pt²
        ok = np.isfinite(px) & np.isfinite(py)
        u = (px[ok] - bx) / bw * w
        v = (py[ok] - by) / bh * h
        count = np.zeros((h + 2, w + 2))
        r = max(1, int(round(diameter)))
        for di in range(r):
            for dj in range(r):
                ii = np.floor(v - diameter / 2 + di + 0.5).astype(int) + 1
                jj = np.floor(u - diameter / 2 + dj + 0.5).astype(int) + 1
                keep = (ii >= 0) & (ii < h + 2) & (jj >= 0) & (jj < w + 2)
                np.add.at(count, (ii[keep], jj[keep]), 1.0)
        a = 1.0 - (1.0 - alpha) ** count[1:-1, 1:-1]
        data = base64.b64encode(png_rgba(a, colour)).decode("ascii")
        return (
            f'<image x="{bx:.2f}" y="{by:.2f}" width="{bw:.2f}" height="{bh:.2f}" preserveAspectRatio="none" '
            f'xlink:href="data:image/png;base64,{data}"/>'
        )


@dataclass
class _Box:
    x0: float
    y0: float
    width: float
    height: float


@dataclass
class Figure:
    """A figure of ``width_in`` × ``height_in`` inches; ``name`` prefixes its SVG ids (unique in a page)."""

    width_in: float
    height_in: float
    name: str = "fig"
    lang: str = "en"
    font_pt: float = 8.5
    title_pt: float = 9.0
    dpi: int = 120
    axes: list[Axes] = field(default_factory=list)
    _legend: tuple | None = None
    _hatches: dict[str, str] = field(default_factory=dict)
    _texts: list[Text] = field(default_factory=list)

    @property
    def size_pt(self) -> tuple[float, float]:
        return self.width_in * PT_PER_IN, self.height_in * PT_PER_IN

    def get_figwidth(self) -> float:
        return self.width_in

    def get_figheight(self) -> float:
        return self.height_in

    def add_axes(self, rect: tuple[float, float, float, float]) -> Axes:
        ax = Axes(self, rect)
        self.axes.append(ax)
        return ax

    def grid(
        self,
        rows: int,
        cols: int,
        *,
        left: float,
        right: float,
        top: float,
        bottom: float,
        hspace: float = 0.2,
        wspace: float = 0.2,
        width_ratios: Sequence[float] | None = None,
        sharex: bool = False,
    ) -> list[list[Axes]]:
        """A grid of axes as matplotlib's ``GridSpec`` places them (``hspace``/``wspace`` as a fraction
        of the mean cell height/width).
        """
        ratios = np.asarray(width_ratios if width_ratios is not None else [1.0] * cols, float)
        cell_h = (top - bottom) / (rows + hspace * (rows - 1))
        tot_w = right - left
        cell_w = tot_w / (cols + wspace * (cols - 1))
        widths = cell_w * cols * ratios / ratios.sum()
        out = []
        first = None
        for i in range(rows):
            row = []
            y_top = top - i * cell_h * (1 + hspace)
            x = left
            for j in range(cols):
                ax = self.add_axes((x, y_top - cell_h, float(widths[j]), cell_h))
                x += float(widths[j]) + wspace * cell_w
                if sharex:
                    first = first or ax
                    ax.sharex = first
                    ax.hide_xticklabels = i < rows - 1
                row.append(ax)
            out.append(row)
        return out

    def legend(self, items: list[tuple], ncols: int, *, handlelength: float = 3.0, markerscale: float = 1.0):
        """One legend centred at the top of the figure (no frame)."""
        self._legend = (items, ncols, handlelength, markerscale)

    def hatch_id(self, hatch: str) -> str:
        key = {"//": "diag", "..": "dots"}.get(hatch, "diag")
        self._hatches[hatch] = f"{self.name}-hatch-{key}"
        return self._hatches[hatch]

    def texts(self) -> list[Text]:
        """Every text drawn (after :meth:`svg`; drawn on first call)."""
        if not self._texts:
            self.svg()
        return list(self._texts)

    # -- output
    def _legend_svg(
        self,
        out: list[str],
        texts: list[Text],
        items: list[tuple],
        ncols: int | None,
        *,
        axes: Axes | None = None,
        X=None,
        Y=None,
        handlelength: float = 3.0,
        markerscale: float = 1.0,
        outside: bool = False,
    ) -> None:
        font = load_font()
        fs = self.font_pt
        em = fs / font.units_per_em
        n = len(items)
        ncols = n if ncols is None else max(1, min(ncols, n))
        # matplotlib fills a legend column by column, the first columns one item longer
        nrows, large = divmod(n, ncols)
        per_col = [nrows + 1] * large + [nrows] * (ncols - large)
        place, k = [], 0
        for c, m in enumerate(per_col):
            place += [(r, c) for r in range(m)]
            k += m
        nrows = max(per_col)
        hl, pad, colsp, row_h = handlelength * fs, 0.8 * fs, 2.0 * fs, 1.2 * fs
        widths = [font.text_width(lab) * em for _, lab, _ in items]
        colw = [
            max((widths[k] for k in range(n) if place[k][1] == c), default=0.0) + hl + pad
            for c in range(ncols)
        ]
        total_w = sum(colw) + colsp * (ncols - 1)
        total_h = nrows * row_h + (nrows - 1) * 0.5 * fs
        fw, fh = self.size_pt
        if axes is None:
            x0 = (fw - total_w) / 2
            y0 = 0.2 * fs + 0.4 * fs
        elif outside:
            # matplotlib's loc="upper left", bbox_to_anchor=(1.01, 1) of the axes, frameon=False: the
            # box's corner past the border pad (0.5 em) and the box's own pad (0.4 em)
            bx, by, bw, _ = axes._box()
            x0, y0 = bx + 1.01 * bw + 0.9 * fs, by + 0.9 * fs
        else:
            bx, by, bw, bh = axes._box()
            bp = 0.4 * fs
            xl, xc, xr = bx + 0.5 * fs + bp, bx + (bw - total_w) / 2, bx + bw - total_w - 0.5 * fs - bp
            yu, yc, yd = by + 0.5 * fs + bp, by + (bh - total_h) / 2, by + bh - total_h - 0.5 * fs - bp
            # matplotlib's "best": the first of its candidate places whose box the fewest line segments
            # and points cross
            corners = [
                (xr, yu),
                (xl, yu),
                (xl, yd),
                (xr, yd),
                (xr, yc),
                (xl, yc),
                (xr, yc),
                (xc, yd),
                (xc, yu),
                (xc, yc),
            ]
            segs = []
            for ln in axes.lines:
                px, py = X(ln.x), Y(ln.y)
                if ln.marker or len(px) < 2:
                    segs.append((px, px, py, py))
                else:
                    segs.append(
                        (
                            np.minimum(px[:-1], px[1:]),
                            np.maximum(px[:-1], px[1:]),
                            np.minimum(py[:-1], py[1:]),
                            np.maximum(py[:-1], py[1:]),
                        )
                    )

            def covered(c):
                cx, cy = c
                n_in = 0
                for x_lo, x_hi, y_lo, y_hi in segs:
                    n_in += int(
                        (
                            (x_hi >= cx - bp)
                            & (x_lo <= cx + total_w + bp)
                            & (y_hi >= cy - bp)
                            & (y_lo <= cy + total_h + bp)
                        ).sum()
                    )
                return n_in

            x0, y0 = min(corners, key=covered)
            out.append(
                f'<rect x="{x0 - bp:.2f}" y="{y0 - bp:.2f}" width="{total_w + 2 * bp:.2f}" '
                f'height="{total_h + 2 * bp:.2f}" rx="2" fill="#ffffff" fill-opacity="0.8" stroke="#cccccc" '
                f'stroke-opacity="0.8" stroke-width="1"/>'
            )
        xs = [x0 + sum(colw[:c]) + colsp * c for c in range(ncols)]
        for k, (kind, lab, style) in enumerate(items):
            r, c = place[k]
            hx = xs[c]
            cy = y0 + r * (row_h + 0.5 * fs) + row_h / 2
            if kind == "line":
                dash = _dash_array(style.linestyle, style.linewidth)
                extra = f' stroke-dasharray="{dash}"' if dash else ""
                out.append(
                    f'<path d="M{hx:.2f} {cy:.2f}h{hl:.2f}" stroke="{style.color}" '
                    f'stroke-width="{style.linewidth}"{extra}/>'
                )
                if style.marker and style.with_line:
                    shape = _marker_path(style.marker, style.markersize / 2)
                    out.append(f'<path d="M{hx + hl / 2:.2f} {cy:.2f}{shape}" fill="{style.color}"/>')
            elif kind == "marker":
                rr = style.markersize / 2
                mx = hx + hl / 2
                tri = (
                    f"M{mx - rr:.2f} {cy - rr:.2f}h{2 * rr:.2f}l{-rr:.2f} {2 * rr:.2f}z"
                    if style.marker == "v"
                    else f"M{mx:.2f} {cy - rr:.2f}l{rr:.2f} {2 * rr:.2f}h{-2 * rr:.2f}z"
                )
                out.append(f'<path d="{tri}" fill="{style.color}"/>')
            elif kind == "dot":
                colour, alpha = style
                rr = 0.5 * math.sqrt(2.0) * markerscale
                out.append(
                    f'<circle cx="{hx + hl / 2:.2f}" cy="{cy:.2f}" r="{rr:.2f}" fill="{colour}" '
                    f'fill-opacity="{alpha}"/>'
                )
            else:
                colour, alpha = style
                out.append(
                    f'<rect x="{hx:.2f}" y="{cy - 0.35 * fs:.2f}" width="{hl:.2f}" height="{0.7 * fs:.2f}" '
                    f'fill="{colour}" fill-opacity="{alpha}"/>'
                )
            texts.append(Text(lab, hx + hl + pad, cy + CAP * fs / 2, fs, "left"))

    def svg(self) -> str:
        """The figure as an SVG element (no XML prolog): text as glyph outlines, no date, no comment."""
        font = load_font()
        fw, fh = self.size_pt
        body: list[str] = []
        texts: list[Text] = []
        for i, ax in enumerate(self.axes):
            ax._render(body, font, f"{self.name}-ax{i}", texts)
        if self._legend is not None:
            items, ncols, hl, ms = self._legend
            self._legend_svg(body, texts, items, ncols, handlelength=hl, markerscale=ms)
        self._texts = texts
        glyphs: dict[int, str] = {}
        text_svg = []
        upem = font.units_per_em
        for t in texts:
            if not t.text:
                continue
            gids = [font.glyph_index(c) for c in t.text]
            width = sum(font.advance(g) for g in gids)
            s = t.size / upem
            dx = {"left": 0.0, "center": -width / 2, "right": -width}[
                t.ha if t.ha in ("left", "center", "right") else "left"
            ]
            uses, pen = [], dx
            for g in gids:
                if font.path(g):
                    glyphs[g] = font.path(g)
                    uses.append(f'<use xlink:href="#{self.name}-g{g}" x="{pen:.0f}"/>')
                pen += font.advance(g)
            rot = f" rotate({t.rotation:g})" if t.rotation else ""
            fill = "" if t.color == "#000000" else f' fill="{t.color}"'
            text_svg.append(
                f'<g transform="translate({t.x:.2f} {t.y:.2f}){rot} scale({s:.6f} {-s:.6f})"{fill}>'
                f"{''.join(uses)}</g>"
            )
        defs = [f'<path id="{self.name}-g{g}" d="{d}"/>' for g, d in glyphs.items()]
        for hatch, hid in self._hatches.items():
            if hatch == "..":
                pat = '<circle cx="3" cy="3" r="0.9" fill="#ffffff"/>'
            else:
                pat = '<path d="M-1 1L1 -1M0 6L6 0M5 7L7 5" stroke="#ffffff" stroke-width="1"/>'
            defs.append(
                f'<pattern id="{hid}" patternUnits="userSpaceOnUse" width="6" height="6">{pat}</pattern>'
            )
        return (
            f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" '
            f'width="{fw:g}pt" height="{fh:g}pt" viewBox="0 0 {fw:g} {fh:g}" version="1.1">'
            f'<defs>{"".join(defs)}</defs><rect width="{fw:g}" height="{fh:g}" fill="#ffffff"/>'
            + "".join(body)
            + "".join(text_svg)
            + "</svg>"
        )
