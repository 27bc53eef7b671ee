"""``omotion run RAW -o FOLDER``: every stage for one recording (ingest → calibrate → fuse → report)."""

from __future__ import annotations

import logging
import shlex
import sys
from pathlib import Path

import click

from .common import echo_json, handle_errors
from .options import filter_option, json_option, list_filters_option, output_option, overwrite_option

log = logging.getLogger("omotion.run")


@click.command("run")
@click.argument("raw", type=click.Path(exists=True, path_type=Path))
@output_option(
    folder=True,
    old=("--out-dir",),
    help="Folder for session.mcap, calibration.json, fused.mcap, report.html, report.pdf (created).",
)
@filter_option(
    help="Filter(s) to run, the first is the main one [default: smoother (the offline quaternion "
    "smoother), with the paper's method (paper) and the first registered of madgwick, vqf, imufusion, "
    "mahony beside it]."
)
@list_filters_option
@click.option(
    "--sweep",
    type=click.Path(exists=True, path_type=Path),
    help="A magnetometer calibration sweep (any format ingest reads) of the same sensor.",
)
@click.option("--method", default="auto", show_default=True, help="Calibration method.")
@click.option("--profile", help="Device profile of the raw export.")
@click.option("--no-pdf", is_flag=True, help="Skip report.pdf.")
@click.option(
    "--pdf-engine", type=click.Choice(["auto", "chromium", "matplotlib"]), default="auto", show_default=True
)
@click.option(
    "--wait",
    is_flag=True,
    help="If another omotion run is writing into the -o folder, wait for it to finish (default: refuse at "
    "once, naming its pid).",
)
@overwrite_option
@json_option
@handle_errors
def run(
    raw: Path,
    output: Path,
    filters: tuple[str, ...],
    sweep: Path | None,
    method: str,
    profile: str | None,
    no_pdf: bool,
    pdf_engine: str,
    wait: bool,
    overwrite: bool,
    as_json: bool,
) -> None:
    """Run ingest → calibrate → fuse → report on RAW with sensible defaults; print where the report is.

    RAW is any recording `omotion ingest` reads (raw export, session MCAP, BROAD HDF5, Tyrex folder).

    A rerun with unchanged input and configs does nothing (the outputs are up to date: run.json holds the
    sha256 of every output, and a missing or changed one is written again). A <stem>.truth.npz beside RAW
    (from `omotion simulate`) adds error tables against the truth.

    One run at a time writes into the -o folder (a second one is refused with the first one's pid, or waits
    with --wait). A run of other inputs or options into a finished folder needs --overwrite, which first
    removes every output of the previous run; a run that was killed or interrupted is simply run again.
    No output may be the input (refused even with --overwrite).
    """
    from ..batch import RunOptions, run_session

    kw = {"filters": tuple(filters)} if filters else {}
    opts = RunOptions(
        **kw,
        sweep=str(sweep) if sweep else None,
        method=method,
        profile=profile,
        pdf=not no_pdf,
        pdf_engine=pdf_engine,
        overwrite=overwrite,
        wait=wait,
        command=" ".join(["omotion", *map(shlex.quote, sys.argv[1:])]),
    )
    out_dir = output
    res = run_session(raw, out_dir, options=opts, raise_errors=True)
    if res.skipped:
        log.warning("outputs in %s are up to date (same input, configs and options): nothing to do", out_dir)
    for n in res.notes:
        log.warning("%s", n)
    if as_json:
        echo_json(
            {
                "report": str(res.report_html),
                "out_dir": res.out_dir,
                "skipped": res.skipped,
                "verdict": res.verdict,
                "pdf_engine": res.pdf_engine,
                "metrics": {m: v for m, v, _ in res.metrics},
            }
        )
    else:
        click.echo(f"report: {res.report_html}")
