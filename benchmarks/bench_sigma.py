"""The smoother's ±2σ on BROAD, judged leave-one-trial-out (LOTO): per-trial 2σ coverage beside total RMSE.

For each trial: the coverage (the bench's definition, :mod:`omotion.fusion.metrics`) of the old rule
(``sigma_scale`` alone), of the σ rule with its defaults (fitted on all trials: in-sample), and
LOTO: the rule's two scales fitted on the other trials (:func:`omotion.fusion.uncertainty.
leave_one_trial_out`), the trial scored with them. ``--residual-gain`` lists the residual gains
to compare (the default's first). Target: 90-98 % on every trial but the one with a magnet fixed to
the sensor.

Run: ``python benchmarks/bench_sigma.py [--data ../shared/data] [--cache /tmp/omotion-sigma]``.
The smoother runs once per trial (rule off); ``--cache DIR`` keeps those runs as ``.npz`` between
calls (never inside the repository; keyed by trial name only, so empty it after changing the filter).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np


def _run(path: Path, cache: Path | None) -> dict[str, np.ndarray]:
    """Smoother (σ rule off) on one trial: the arrays the σ fit needs, cached as npz."""
    f = None if cache is None else cache / f"{path.stem}.npz"
    if f is not None and f.is_file():
        with np.load(f) as z:
            return dict(z)
    from omotion.fusion.api import prepare_inputs, run_filter
    from omotion.fusion.uncertainty import RULE_OFF
    from omotion.ingest.broad import read_broad

    rec = read_broad(path)
    inputs = prepare_inputs(rec, None)
    o = run_filter("smoother", inputs, RULE_OFF)
    mag = np.full((len(o), 3), np.nan) if inputs.mag is None else np.asarray(inputs.mag, dtype=float)
    out = {
        "quat": o.quat,
        "cov": o.cov_rad2,
        "q_true": rec.truth.quat,
        "movement": rec.truth.movement,
        "mag": mag,
        "mag_used": o.diagnostics["mag_used"],
        "heading_correction": o.diagnostics.get("heading_correction_rad", np.zeros(len(o))),
        "gyr": np.asarray(inputs.gyr, dtype=float),
        "bias": o.gyro_bias_rad_s,
        "fs": np.float64(inputs.sample_rate_hz),
    }
    if f is not None:
        cache.mkdir(parents=True, exist_ok=True)
        tmp = f.with_suffix(".tmp.npz")
        np.savez(tmp, **out)
        tmp.replace(f)
    return out


def _trial(name: str, a: dict[str, np.ndarray], base):
    from omotion.fusion.uncertainty import sigma_trial
    from omotion.records import Orientation

    n = len(a["quat"])
    o = Orientation(
        filter="smoother",
        time_ns=np.arange(n),
        quat=a["quat"],
        euler_deg=np.zeros((n, 3)),
        cov_rad2=a["cov"],
        gyro_bias_rad_s=a["bias"],
        diagnostics={"mag_used": a["mag_used"], "heading_correction_rad": a["heading_correction"]},
    )
    return sigma_trial(name, o, a["q_true"], a["movement"], a["mag"], float(a["fs"]), base, a["gyr"])


def _variants(uncertainty):
    """The rules compared, name → grids: today's two scales and the per-session terms."""
    G = uncertainty.SigmaGrids
    full = G()
    return {
        "scales (c_h, c_t)": uncertainty.SCALES_ONLY,
        "scales + floor": G(correction=(0.0,), rate=(0.0,)),
        "scales + heading correction": G(rate=(0.0,), floor=(0.0,)),
        "scales + tilt rate": G(correction=(0.0,), floor=(0.0,)),
        "per-session (all terms)": full,
    }


def main(argv: list[str] | None = None) -> int:
    from omotion.evaluation import broad_trials
    from omotion.fusion import smoother as S
    from omotion.fusion import uncertainty as U
    from omotion.fusion.api import filter_params

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
    )
    ap.add_argument("--cache", type=Path, default=None, help="folder for the per-trial runs (npz)")
    ap.add_argument("--trials", default="", help="comma-separated trial prefixes (default: all)")
    ap.add_argument("--rules", default="", help="comma-separated rule names (default: all); see the table")
    a = ap.parse_args(argv)
    folder = a.data / "broad"
    if not folder.is_dir():
        print(f"BROAD not found at {folder}: table skipped")
        return 0
    params = filter_params("smoother")
    rule = S.sigma_model(params)
    wanted = [t for t in a.trials.split(",") if t]
    runs = {
        p.stem: _run(p, a.cache)
        for p in broad_trials(folder)
        if not wanted or any(p.stem.startswith(t) for t in wanted)
    }
    base = dataclasses.replace(
        rule, heading_scale=1.0, tilt_scale=1.0, floor_deg=0.0, correction_gain=0.0, tilt_rate_s=0.0
    )
    trials = [_trial(k, v, base) for k, v in runs.items()]
    old = U.SigmaModelParams()  # sigma_scale alone (already in the stored covariance)
    print(
        f"after sigma_scale {params.sigma_scale:g}; defaults: heading {rule.heading_scale:g}, tilt "
        f"{rule.tilt_scale:g}, floor {rule.floor_deg:g}°, correction gain {rule.correction_gain:g} "
        f"(window {rule.correction_window_s:g} s), tilt rate {rule.tilt_rate_s * 1e3:g} ms (window "
        f"{rule.rate_window_s:g} s)"
    )
    print(
        "2σ coverage %: 'total' is the bench's (total error within 2·sqrt(trace cov)); heading and "
        "inclination per component; 'old' = sigma_scale alone; 'default' = the rule as configured"
    )
    chosen = [r for r in a.rules.split(",") if r]
    for label, grids in _variants(U).items():
        if chosen and label not in chosen:
            continue
        loto = U.leave_one_trial_out(trials, base, grids)
        rows, full = loto.rows, loto.all_trials
        fp = full.params
        print(
            f"== {label}: fitted on all trials: heading {fp.heading_scale:g}, tilt {fp.tilt_scale:g}, "
            f"floor {fp.floor_deg:g}°, correction {fp.correction_gain:g}, tilt rate "
            f"{fp.tilt_rate_s * 1e3:g} ms"
        )
        print(
            f"{'trial':<46}{'RMSE °':>7}{'old':>6}{'default':>8}{'LOTO total':>11}{'head':>6}{'incl':>6}"
            f"{'c_h':>6}{'c_t':>6}{'b°':>6}{'g_h':>5}{'g_t ms':>7}"
        )
        for t, r in zip(trials, rows, strict=True):
            q = r.params
            print(
                f"{t.name:<46}{t.rmse_deg:>7.2f}{U.coverage_pct(t, old):>6.1f}{U.coverage_pct(t, rule):>8.1f}"
                f"{r.coverage_pct:>11.1f}{r.heading_coverage_pct:>6.1f}{r.inclination_coverage_pct:>6.1f}"
                f"{q.heading_scale:>6.2f}{q.tilt_scale:>6.2f}{q.floor_deg:>6.2f}{q.correction_gain:>5.1f}"
                f"{q.tilt_rate_s * 1e3:>7.1f}"
            )
        for what, vals in (
            ("total", [r.coverage_pct for r in rows]),
            ("heading", [r.heading_coverage_pct for r in rows]),
            ("inclination", [r.inclination_coverage_pct for r in rows]),
        ):
            v = np.array([x for x, t in zip(vals, trials, strict=True) if not t.name.startswith("27_")])
            print(
                f"LOTO {what} (without 27): {int(((v >= 90) & (v <= 98)).sum())} of {len(v)} trials in "
                f"90-98 %, {int((v >= 90).sum())} at >= 90 %, median {np.median(v):.1f} %, "
                f"min {v.min():.1f} %"
            )
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
