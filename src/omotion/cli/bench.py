"""``omotion bench``: the fusion benchmark tables (Table I, BROAD, speed). Tables, not assertions."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import click

from .common import echo_json, handle_errors
from .options import filter_option, json_option, list_filters_option


def _filters_option(fn):
    """--filter (the shared spelling; --filters, its spelling before, kept for one release) and
    --list-filters.
    """
    fn = filter_option(help="Filter(s) to score [default: every registered filter].", old=("--filters",))(fn)
    return list_filters_option(fn)


def _names(filters: str | None) -> list[str] | None:
    return [f.strip() for f in filters.split(",") if f.strip()] if filters else None


def _f(v, fmt="{:.2f}") -> str:
    return "-" if v is None else fmt.format(v)


def format_table1(setup, rows) -> str:
    """The Table I rows as the text table `omotion bench table1` prints (degrees), the paper's beside."""
    lines = [
        f"Table I protocol: true yaw 10 deg; seed {setup.seed}, {setup.sample_rate_hz:g} Hz, sensor "
        f"{setup.sensor}; calibration error: offset {list(setup.mag_offset_error_ut)} uT, fitting "
        f"max {setup.mag_fitting_error_max:.4f}, gyro bias {list(setup.gyro_bias_error_rad_s)} rad/s",
        "yaw = mean over the second half of each hold; +-2sigma = mean reported 2 sigma of yaw",
        f"{'filter':14s} {'pitch':>6s} {'yaw':>8s} {'error':>8s} {'+-2sigma':>9s} "
        f"{'paper':>7s} {'paper ref':>9s}",
    ]
    for r in rows:
        lines.append(
            f"{r.filter:14s} {r.pitch_deg:6.0f} {r.yaw_deg:8.2f} {r.yaw_error_deg:+8.2f} "
            f"{_f(r.yaw_2sigma_deg):>9s} {_f(r.paper_method_deg):>7s} {_f(r.paper_reference_deg):>9s}"
        )
    return "\n".join(lines)


def format_broad(rows) -> str:
    """The BROAD rows as the text table `omotion bench broad` prints (RMSE in degrees, 2σ coverage in %)."""
    rows = list(rows)
    w = max([len("trial")] + [len(r.trial) for r in rows])
    lines = [
        "BROAD: RMSE (deg) over movement samples, NaN truth skipped; cov2s = share of samples with "
        "total error <= reported 2 sigma",
        f"{'trial':{w}s} {'filter':14s} {'total':>7s} {'heading':>8s} {'incl':>7s} {'cov2s%':>7s}",
    ]
    for r in rows:
        lines.append(
            f"{r.trial:{w}s} {r.filter:14s} {r.total_rmse_deg:7.2f} {r.heading_rmse_deg:8.2f} "
            f"{r.inclination_rmse_deg:7.2f} {_f(r.coverage_2sigma_pct, '{:.1f}'):>7s}"
        )
    # each filter against VQF trial by trial (the "no trial worse than VQF by > 0.5°")
    vqf = {r.trial: r.total_rmse_deg for r in rows if r.filter == "vqf" and r.trial != "mean"}
    if vqf:
        for name in dict.fromkeys(r.filter for r in rows if r.filter != "vqf"):
            d = [
                (r.total_rmse_deg - vqf[r.trial], r.trial)
                for r in rows
                if r.filter == name and r.trial in vqf
            ]
            if d:
                worst, trial = max(d)
                better = sum(x < 0 for x, _ in d)
                lines.append(
                    f"{name} vs vqf, total: better on {better} of {len(d)} trials, "
                    f"worst difference {worst:+.2f} ({trial})"
                )
    return "\n".join(lines)


def format_speed(rows) -> str:
    """The speed rows as the text table `omotion bench speed` prints (samples per second)."""
    lines = [f"{'implementation':58s} {'samples/s':>12s}  note"]
    for r in rows:
        lines.append(f"{r.name:58s} {r.samples_per_s:12.3e}  {r.note}")
    return "\n".join(lines)


@click.group("bench")
def bench() -> None:
    """Fusion benchmarks: the paper's Table I, BROAD, speed."""


@bench.command("table1")
@_filters_option
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--rate", "rate_hz", type=float, default=100.0, show_default=True)
@json_option
@handle_errors
def table1_cmd(filters: tuple[str, ...], seed: int, rate_hz: float, as_json: bool) -> None:
    """Simulate the Table I protocol and print yaw per filter and pitch beside the paper's rows."""
    from .. import evaluation as b

    setup, rows = b.table1(list(filters) or None, seed=seed, sample_rate_hz=rate_hz)
    if as_json:
        echo_json({"setup": dataclasses.asdict(setup), "rows": [dataclasses.asdict(r) for r in rows]})
    else:
        click.echo(format_table1(setup, rows))


@bench.command("broad")
@click.argument("folder", type=click.Path(exists=True, file_okay=False, path_type=Path))
@_filters_option
@click.option("--trials", default=None, help="Comma-separated trial name prefixes (default: all).")
@json_option
@handle_errors
def broad_cmd(folder: Path, filters: tuple[str, ...], trials: str | None, as_json: bool) -> None:
    """Score every filter on every BROAD trial in FOLDER."""
    from .. import evaluation as b

    rows = b.broad(folder, list(filters) or None, _names(trials))
    if as_json:
        echo_json([dataclasses.asdict(r) for r in rows])
    else:
        click.echo(format_broad(rows))


@bench.command("speed")
@_filters_option
@click.option("--samples", type=click.IntRange(min=1000), default=1_000_000, show_default=True)
@json_option
@handle_errors
def speed_cmd(filters: tuple[str, ...], samples: int, as_json: bool) -> None:
    """Samples/s per filter beside VQF, imufusion, ahrs Madgwick and a filterpy loop."""
    from .. import evaluation as b

    rows = b.speed(list(filters) or None, samples=samples)
    if as_json:
        echo_json([dataclasses.asdict(r) for r in rows])
    else:
        click.echo(format_speed(rows))
