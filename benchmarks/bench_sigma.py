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

RULE_OFF = {"sigma_heading_scale": 1.0, "sigma_tilt_scale": 1.0, "sigma_residual_gain": 0.0}


def _run(path: Path, cache: Path | None) -> dict[str, np.ndarray]:
    """Smoother (σ rule off) on one trial: the arrays the σ fit needs, cached as npz."""
    f = None if cache is None else cache / f"{path.stem}.npz"
    if f is not None and f.is_file():
        with np.load(f) as z:
            return dict(z)
    from omotion.fusion.api import prepare_inputs, run_filter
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
        diagnostics={"mag_used": a["mag_used"]},
    )
    return sigma_trial(name, o, a["q_true"], a["movement"], a["mag"], float(a["fs"]), base)


def main(argv: list[str] | None = None) -> int:
    from omotion.evaluation import broad_trials
    from omotion.fusion import smoother as S
    from omotion.fusion.api import filter_params
    from omotion.fusion.uncertainty import SigmaModelParams, coverage_pct, leave_one_trial_out

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument(
        "--data", type=Path, default=Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
    )
    ap.add_argument("--cache", type=Path, default=None, help="folder for the per-trial runs (npz)")
    ap.add_argument("--trials", default="", help="comma-separated trial prefixes (default: all)")
    ap.add_argument("--residual-gain", default="", help="comma-separated residual gains to compare")
    a = ap.parse_args(argv)
    folder = a.data / "broad"
    if not folder.is_dir():
        print(f"BROAD not found at {folder}: table skipped")
        return 0
    params = filter_params("smoother")
    rule = S.sigma_model(params)
    gains = [rule.residual_gain] + [float(g) for g in a.residual_gain.split(",") if g]
    wanted = [t for t in a.trials.split(",") if t]
    runs = {
        p.stem: _run(p, a.cache)
        for p in broad_trials(folder)
        if not wanted or any(p.stem.startswith(t) for t in wanted)
    }
    for gain in gains:
        base = dataclasses.replace(rule, residual_gain=gain)
        trials = [_trial(k, v, base) for k, v in runs.items()]
        old = SigmaModelParams()  # sigma_scale alone (already in the stored covariance)
        loto = leave_one_trial_out(trials, base)
        rows, full = loto.rows, loto.all_trials
        print(
            "σ rule: heading scale fitted on the heading coverage, tilt scale on the inclination coverage, "
            f"LOTO; residual gain {gain:g} (low-pass {base.residual_lowpass_s:g} s, RMS window "
            f"{base.residual_window_s:g} s); after sigma_scale {params.sigma_scale:g}. "
            "Fitted on all trials: "
            f"heading {full.params.heading_scale:g}, tilt {full.params.tilt_scale:g} (defaults "
            f"{rule.heading_scale:g}, {rule.tilt_scale:g})"
        )
        print(
            "2σ coverage %: 'total' is the bench's (total error within 2·sqrt(trace cov)); heading and "
            "inclination per component; 'old' = sigma_scale alone"
        )
        print(
            f"{'trial':<46}{'RMSE °':>7}{'old total':>10}{'all-fit total':>14}{'LOTO total':>11}"
            f"{'LOTO head':>10}{'LOTO incl':>10}{'c_h':>6}{'c_t':>6}"
        )
        for t, r in zip(trials, rows, strict=True):
            print(
                f"{t.name:<46}{t.rmse_deg:>7.2f}{coverage_pct(t, old):>10.1f}"
                f"{full.coverage_pct[t.name][0]:>14.1f}"
                f"{r.coverage_pct:>11.1f}{r.heading_coverage_pct:>10.1f}{r.inclination_coverage_pct:>10.1f}"
                f"{r.params.heading_scale:>6.2f}{r.params.tilt_scale:>6.2f}"
            )
        for label, vals in (
            ("total", [r.coverage_pct for r in rows]),
            ("heading", [r.heading_coverage_pct for r in rows]),
            ("inclination", [r.inclination_coverage_pct for r in rows]),
        ):
            v = np.array(vals)
            print(
                f"LOTO {label}: {int(((v >= 90) & (v <= 98)).sum())} of {len(v)} trials in 90-98 %, "
                f"{int((v >= 90).sum())} at >= 90 %, median {np.median(v):.1f} %, min {v.min():.1f} %"
            )
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
