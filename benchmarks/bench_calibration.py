"""Calibration benchmark: accuracy on the real Tyrex phone sweeps beside the phones' own calibrated stream,
recovery on simulated sweeps with known truth, what the accelerometer calibration changes in the
orientation of simulated sessions, and fit time on a 1-M-sample session per method.

Usage: ``python benchmarks/bench_calibration.py --data ../shared/data`` (``make bench`` runs it).
Numbers are printed, never asserted: the machines are shared, read the timings as indications.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

METHODS = ("minmax", "sphere", "ellipsoid", "auto")


def _print_header(hdr: str) -> None:
    print(hdr)
    print("-" * len(hdr))


def _tyrex_table(root: Path) -> None:
    from omotion.calibration import fit_magnetometer
    from omotion.errors import OmotionError
    from omotion.ingest.tyrex import read_tyrex_magcal

    folders = sorted(p for p in (root / "tyrex_magcal").glob("*/calib_mag_*") if p.is_dir())
    if not folders:
        print(f"tyrex_magcal not found under {root}: real-sweep table skipped")
        return
    print(
        "Real sweeps (tyrex_magcal): norm std and residual of |M| - B over the samples kept; "
        "OS = the phone's own calibrated stream"
    )
    hdr = (
        f"{'recording':<24}{'method':<11}{'chosen':<11}{'B µT':>8}{'std µT':>9}{'std %':>8}"
        f"{'resid µT':>10}{'cover %':>9}{'dip std°':>9}{'excl':>6}{'OS std µT':>11}{'OS std %':>10}"
    )
    _print_header(hdr)
    for f in folders:
        try:
            rec, _, os_m = read_tyrex_magcal(f)
        except OmotionError as exc:
            print(f"{f.name:<24}unreadable: {exc}")
            continue
        n = np.linalg.norm(os_m, axis=1)
        os_std, os_pct = n.std(), 100 * n.std() / n.mean()
        for meth in METHODS:
            try:
                c = fit_magnetometer(rec, meth)
            except OmotionError as exc:
                print(f"{f.name:<24}{meth:<11}error: {exc}")
                continue
            k = c.metrics
            dip = f"{k.dip_std_deg:.2f}" if k.dip_std_deg is not None else "-"
            print(
                f"{f.name:<24}{meth:<11}{c.method:<11}{c.field_ut:>8.2f}{k.norm_std_ut:>9.3f}"
                f"{k.norm_std_pct:>8.2f}{k.residual_ut:>10.3f}{k.coverage_pct:>9.0f}{dip:>9}"
                f"{k.samples_excluded:>6d}{os_std:>11.3f}{os_pct:>10.2f}"
            )


def _sweep(n: int, seed: int, episodes=()):
    """A seeded sweep with known hard and soft iron (the same construction as the tests' calsim)."""
    from scipy.spatial.transform import Rotation

    from omotion.conventions import NS_PER_S, STANDARD_GRAVITY
    from omotion.records import Recording, SessionInfo

    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    e = np.column_stack(
        [
            2 * np.pi * 0.09 * t + 0.3,
            1.35 * np.sin(2 * np.pi * 0.067 * t + 0.2),
            np.pi * np.sin(2 * np.pi * 0.041 * t + 0.1),
        ]
    )
    R = Rotation.from_euler("ZYX", e)
    F = np.array([[1.08, 0.03, -0.02], [0.03, 0.94, 0.04], [-0.02, 0.04, 1.0]])
    F /= np.linalg.det(F) ** (1 / 3)
    h = np.array([25.0, -40.0, 12.0])
    b_e = 48.0 * np.array([0.0, np.cos(np.deg2rad(60)), -np.sin(np.deg2rad(60))])
    raw = R.inv().apply(b_e) @ np.linalg.inv(F).T + h
    dist = np.zeros(n, dtype=bool)
    for s0, s1, amp in episodes:
        sel = (t >= s0) & (t < s1)
        d = rng.normal(size=3)
        raw[sel] += amp * d / np.linalg.norm(d)
        dist |= sel
    raw += rng.normal(scale=0.3, size=(n, 3))
    acc = R.inv().apply([0, 0, STANDARD_GRAVITY]) + rng.normal(scale=0.02, size=(n, 3))
    gyr = rng.normal(scale=0.003, size=(n, 3))
    rec = Recording(
        time_ns=np.round(t * NS_PER_S).astype(np.int64),
        acc=acc,
        gyr=gyr,
        mag=raw,
        info=SessionInfo(session=f"bench-{n}"),
    )
    return rec, h, F, dist


def _sim_table() -> None:
    from omotion.calibration import fit_magnetometer

    print(
        "\nSimulated sweeps (60 s, 100 Hz, hard iron 49 µT, soft iron up to 8 %, noise 0.3 µT), "
        "truth known; with two disturbance episodes (9 % of samples)"
    )
    hdr = (
        f"{'case':<14}{'method':<11}{'chosen':<11}{'|dOFFSET| µT':>13}{'dFITTING %':>12}{'resid µT':>10}"
        f"{'excl':>7}"
    )
    _print_header(hdr)
    for case, eps in (("clean", ()), ("disturbed", ((20, 24, 40.0), (40, 41, 80.0)))):
        rec, h, F, dist = _sweep(6000, 3, eps)
        for meth in METHODS:
            c = fit_magnetometer(rec, meth)
            dF = 100 * np.linalg.norm(c.fitting - F) / np.linalg.norm(F)
            print(
                f"{case:<14}{meth:<11}{c.method:<11}{np.linalg.norm(c.offset_ut - h):>13.3f}{dF:>12.3f}"
                f"{c.metrics.residual_ut:>10.3f}{c.metrics.samples_excluded:>7d}"
                + (f"  (disturbed: {int(dist.sum())})" if eps and meth == "minmax" else "")
            )


def _timing_table(n: int, repeats: int) -> None:
    from omotion.calibration import fit_magnetometer

    rec, h, F, _ = _sweep(n, 5, ((100, 130, 40.0), (2000, 2010, 80.0)))
    print(
        f"\nFit time, {n:,} samples ({n / 100 / 3600:.1f} h at 100 Hz, two disturbance episodes), "
        f"best and median of {repeats} (target < 1 s)"
    )
    try:
        load = "load average " + " ".join(f"{x:.1f}" for x in os.getloadavg())
    except OSError:
        load = "load average unknown"
    print(f"wall clock and this process's CPU time; {load} on {os.cpu_count()} CPUs")
    hdr = (
        f"{'method':<11}{'wall best s':>12}{'wall med s':>11}{'CPU best s':>11}{'|dOFFSET| µT':>14}"
        f"{'excl':>8}"
    )
    _print_header(hdr)
    for meth in METHODS:
        wall, cpu = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            c = fit_magnetometer(rec, meth)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        print(
            f"{meth:<11}{min(wall):>12.3f}{float(np.median(wall)):>11.3f}{min(cpu):>11.3f}"
            f"{np.linalg.norm(c.offset_ut - h):>14.3f}{c.metrics.samples_excluded:>8d}"
        )


def _acc_table(seeds: int) -> None:
    """What the accelerometer calibration changes in the smoother's orientation (simulated sessions)."""
    import dataclasses

    from omotion.calibration import calibrate, detect_rest
    from omotion.calibration.accelerometer import fit_accelerometer, static_positions
    from omotion.conventions import orientation_errors_deg
    from omotion.fusion.api import prepare_inputs, run_filter
    from omotion.simulation import SensorModel, simulate

    typical = SensorModel.typical()
    sensors = (
        ("typical", typical),
        (
            "typical, acc bias 0.15 m/s², no misalignment",
            dataclasses.replace(typical, acc_bias_mps2=0.15, misalignment_rad=0.0),
        ),
    )
    print(
        f"\nAccelerometer calibration: smoother RMSE vs truth over a simulated paper-protocol session "
        f"(calibrated from it and a figure-8 sweep), mean of {seeds} simulated devices"
    )
    hdr = f"{'sensor':<46}{'accelerometer':<40}{'inclination °':>14}{'heading °':>11}"
    _print_header(hdr)
    for label, sensor in sensors:
        res: dict[str, list[tuple[float, float]]] = {}
        for seed in range(seeds):
            dev = seed + 100
            rec = simulate("paper-protocol", seed=seed, device_seed=dev, sensor=sensor)
            sweep = simulate("figure8", seed=seed + 1, device_seed=dev, sensor=sensor)
            poses = simulate("static", seed=seed + 2, device_seed=dev, sensor=sensor)
            cal = calibrate(rec, sweep=sweep)
            six = fit_accelerometer(static_positions(poses, detect_rest(poses)[0])[0])
            for name, c in (
                ("not calibrated", dataclasses.replace(cal, acc=None)),
                ("from the session's and sweep's rests", cal),
                ("from six static poses (static motion)", dataclasses.replace(cal, acc=six)),
            ):
                q = run_filter("smoother", prepare_inputs(rec, c)).quat
                e = orientation_errors_deg(q, rec.truth.quat)
                res.setdefault(name, []).append(
                    (
                        float(np.sqrt(np.mean(e["inclination"] ** 2))),
                        float(np.sqrt(np.mean(e["heading"] ** 2))),
                    )
                )
        for name, v in res.items():
            inc, head = np.mean(v, axis=0)
            print(f"{label:<46}{name:<40}{inc:>14.3f}{head:>11.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--samples", type=int, default=1_000_000, help="size of the timing session")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--acc-devices", type=int, default=5, help="simulated devices of the accelerometer table")
    args = ap.parse_args(argv)
    _tyrex_table(Path(args.data))
    _sim_table()
    _acc_table(args.acc_devices)
    _timing_table(args.samples, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
