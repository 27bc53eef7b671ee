"""The joint section of a multi-sensor report: flexion over time with ±2σ, range of motion,
repetitions with their peak flexion, and the calibration quality of the joint and of every sensor.

Compute (:func:`joint_summary`, a typed record), figure (:func:`joint_figure`, pure: a
:class:`matplotlib.figure.Figure`, no pyplot) and HTML (:func:`joint_section_html`) are apart; the
words come from :mod:`omotion.reports.i18n`. Repetitions are :func:`omotion.reports.motion.find_repetitions`
on the flexion angle (the one-sensor report's detector).
"""

from __future__ import annotations

import html as _html
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from .analysis_types import RepetitionResult

__all__ = ["JointSummary", "joint_summary", "joint_figure", "joint_section_html"]


@dataclass(frozen=True)
class JointSummary:
    """What the report says about a joint (angles in degrees, times in s from the first sample)."""

    joint: str
    side: str
    no_mag: bool
    flexion_min_deg: float
    flexion_max_deg: float
    repetitions: RepetitionResult
    peak_flexion_deg: tuple[float, ...]
    calibration_verdict: str
    calibration_reasons: tuple[str, ...]
    calibration_metrics: dict[str, float] = field(default_factory=dict)
    sensor_verdicts: dict[str, str] = field(default_factory=dict)
    median_sigma_deg: float = float("nan")

    @property
    def range_deg(self) -> float:
        return self.flexion_max_deg - self.flexion_min_deg


def _series(jres: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ja = jres.angles
    t = (np.asarray(ja.time_ns, dtype=np.int64) - int(jres.t0_ns)) / 1e9
    fl = np.asarray(ja.angles_deg, dtype=float)[:, 0]
    sig = np.full_like(fl, np.nan) if ja.sigma_deg is None else np.asarray(ja.sigma_deg, dtype=float)[:, 0]
    return t, fl, sig


def joint_summary(jres: Any, sensor_verdicts: Mapping[str, str] | None = None) -> JointSummary:
    """The report's numbers for a :class:`omotion.jointrun.JointResult`."""
    from .motion import find_repetitions

    t, fl, sig = _series(jres)
    reps = find_repetitions(t, fl, axis="flexion")
    peaks = tuple(float(fl[int(np.searchsorted(t, r.peak_s))]) for r in reps.repetitions)
    cal = jres.calibration
    return JointSummary(
        joint=jres.request.joint,
        side=jres.request.side,
        no_mag=bool(jres.angles.no_mag),
        flexion_min_deg=float(np.nanmin(fl)),
        flexion_max_deg=float(np.nanmax(fl)),
        repetitions=reps,
        peak_flexion_deg=peaks,
        calibration_verdict=cal.gate.verdict,
        calibration_reasons=tuple(cal.gate.reasons),
        calibration_metrics={k: float(v) for k, v in cal.metrics.items()},
        sensor_verdicts=dict(sensor_verdicts or {}),
        median_sigma_deg=float(np.nanmedian(sig)) if np.isfinite(sig).any() else float("nan"),
    )


def joint_figure(
    t_s: np.ndarray,
    flexion_deg: np.ndarray,
    sigma_deg: np.ndarray,
    *,
    peaks_s: tuple[float, ...] = (),
    peaks_deg: tuple[float, ...] = (),
    ylabel: str = "flexion (°)",
    xlabel: str = "time (s)",
    band_label: str = "±2σ",
) -> Figure:
    """Flexion over time with its ±2σ band and the repetitions' peaks (min/max envelope decimated)."""
    from .figures import PALETTE, _new, envelope, safe_label

    line, peak = PALETTE["blue"], PALETTE["vermillion"]  # Okabe–Ito, as every report figure
    fig = _new(3.0)
    ax = fig.add_axes((0.08, 0.17, 0.9, 0.7))
    t = np.asarray(t_s, dtype=float)
    fl = np.asarray(flexion_deg, dtype=float)
    sig = np.asarray(sigma_deg, dtype=float)
    if np.isfinite(sig).any():
        s = np.nan_to_num(sig, nan=0.0)
        tb, lo, hi = envelope(t, fl - 2 * s, fl + 2 * s)
        ax.fill_between(tb, lo, hi, color=line, alpha=0.25, linewidth=0, label=safe_label(band_label))
    te, e = envelope(t, fl)
    ax.plot(te, e, color=line, linewidth=0.8, label=safe_label(ylabel))
    if peaks_s:
        ax.plot(peaks_s, peaks_deg, "v", color=peak, markersize=4, linestyle="none")
    ax.set_xlabel(safe_label(xlabel))
    ax.set_ylabel(safe_label(ylabel))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=2, fontsize=8, frameon=False)
    return fig


def _table(rows: list[tuple[str, str]]) -> str:
    return (
        "<table>"
        + "".join(f"<tr><th>{_html.escape(k)}</th><td>{_html.escape(v)}</td></tr>" for k, v in rows)
        + "</table>"
    )


def joint_section_html(
    jres: Any, sensor_verdicts: Mapping[str, str] | None = None, *, lang: str = "en"
) -> str:
    """``<section id="joint-<name>">``: the joint first in the multi-sensor report."""
    from .figures import figure_svg
    from .i18n import messages, number

    L = messages(lang)
    s = joint_summary(jres, sensor_verdicts)
    t, fl, sig = _series(jres)
    reps = s.repetitions.repetitions
    fig = joint_figure(
        t,
        fl,
        sig,
        peaks_s=tuple(r.peak_s for r in reps),
        peaks_deg=s.peak_flexion_deg,
        ylabel=L["joint_flexion_axis"],
        xlabel=L["joint_time_axis"],
        band_label=L["joint_band"],
    )
    title = L["joint_title"].format(
        joint=L.get(f"joint_{s.joint}", s.joint), side=L.get(f"side_{s.side}", s.side)
    )

    def num(x: float, d: int = 1) -> str:
        return number(x, d, lang)

    rom = [
        (L["joint_rom"], f"{num(s.flexion_min_deg)}–{num(s.flexion_max_deg)}°"),
        (L["joint_range"], f"{num(s.range_deg)}°"),
        (L["joint_reps"], str(s.repetitions.count)),
        (L["joint_sigma"], f"{num(s.median_sigma_deg, 2)}°"),
        (L["joint_heading"], L["joint_no_mag"] if s.no_mag else L["joint_with_mag"]),
    ]
    rep_rows = "".join(
        f"<tr><td>{r.index}</td><td>{num(r.peak_s)}</td><td>{num(p)}°</td></tr>"
        for r, p in zip(reps, s.peak_flexion_deg, strict=True)
    )
    cal_rows = [(L["joint_cal_verdict"], s.calibration_verdict)]
    if s.calibration_reasons:
        cal_rows.append((L["joint_cal_reasons"], "; ".join(s.calibration_reasons)))
    cal_rows += [(k, num(v, 2)) for k, v in sorted(s.calibration_metrics.items())]
    sensor_rows = [(L["joint_sensor_cal"].format(sensor=n), v) for n, v in s.sensor_verdicts.items()]
    return "\n".join(
        [
            f'<section class="joint" id="joint-{_html.escape(s.joint)}">',
            f"<h2>{_html.escape(title)}</h2>",
            f'<figure class="joint-figure">{figure_svg(fig)}'
            f"<figcaption>{_html.escape(L['joint_caption'])}</figcaption></figure>",
            _table(rom),
            f"<h3>{_html.escape(L['joint_reps_title'])}</h3>",
            f"<table><tr><th>#</th><th>{_html.escape(L['joint_rep_time'])}</th>"
            f"<th>{_html.escape(L['joint_rep_peak'])}</th></tr>{rep_rows}</table>",
            f"<h3>{_html.escape(L['joint_cal_title'])}</h3>",
            _table(cal_rows + sensor_rows),
            "</section>",
        ]
    )
