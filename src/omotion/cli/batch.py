"""``omotion batch STUDY_DIR -o FOLDER [--jobs N] [--executor process|dask] [--scheduler ADDRESS]``."""

from __future__ import annotations

import logging
import math
import sys
import time
from pathlib import Path

import click

from .common import echo_json, handle_errors
from .options import filter_option, json_option, lang_option, list_filters_option, output_option, paper_option

log = logging.getLogger("omotion.batch")

#: Seconds between two progress lines on stderr.
PROGRESS_INTERVAL_S = 1.0


def _start_workers(ctx: click.Context, param: click.Parameter, value):
    """Callback of --jobs, --executor and --scheduler (eager: handled before the other options, whose
    --filter loads the filter registry): once the three are known, the forkserver the workers fork
    from is started, so that its preload of the pipeline (seconds) runs beside this process's own
    imports and reading of the sessions (:func:`omotion.executors.start_forkserver`).
    """
    seen = {**ctx.params, param.name: value}
    if not ctx.resilient_parsing and {"jobs", "executor", "scheduler"} <= seen.keys():
        scheduler = seen["scheduler"]
        executor = seen["executor"] or ("dask" if scheduler else "process")
        if not (scheduler and executor == "process"):  # a usage error, said by the command
            from ..executors import start_forkserver

            start_forkserver(seen["jobs"], executor, scheduler)
    return value


@click.command("batch")
@click.argument("study_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@output_option(
    folder=True,
    old=("--out-dir",),
    help="Folder for one subfolder per session, study.csv, study.html and study.pdf.",
)
@click.option(
    "-j",
    "--jobs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    is_eager=True,
    callback=_start_workers,
    help="Sessions run in parallel.",
)
@click.option(
    "--executor",
    type=click.Choice(["process", "dask"]),
    default=None,
    is_eager=True,
    callback=_start_workers,
    help="process: a local process pool [default]; dask: a dask.distributed cluster (the default with "
    "--scheduler).",
)
@click.option(
    "--scheduler",
    is_eager=True,
    callback=_start_workers,
    help="Dask scheduler address (tcp://host:8786): the study runs on that cluster. Without it, "
    "--executor dask starts a LocalCluster.",
)
@filter_option(help="Filter(s) to run on every session, the first is the main one [default: as omotion run].")
@list_filters_option
@click.option(
    "--sweep",
    type=click.Path(exists=True, path_type=Path),
    help="A magnetometer sweep used for every session (any format ingest reads).",
)
@click.option("--no-pdf", is_flag=True, help="Skip the PDF reports (the sessions' and study.pdf).")
@paper_option
@lang_option
@click.option(
    "--wait",
    is_flag=True,
    help="If another omotion process is writing into the -o folder or a session folder, wait for it "
    "(default: refuse, naming its pid).",
)
@json_option
@click.pass_context
@handle_errors
def batch(
    ctx: click.Context,
    study_dir: Path,
    output: Path,
    jobs: int,
    executor: str | None,
    scheduler: str | None,
    filters: tuple[str, ...],
    sweep: Path | None,
    no_pdf: bool,
    paper: str,
    lang: str | None,
    wait: bool,
    as_json: bool,
) -> None:
    """Run every session of STUDY_DIR (every format ingest reads) and write the study outputs.

    A failing session is reported in study.csv/study.html and does not stop the others (exit code 1
    when any failed). Sessions whose input, configs and options have not changed, and whose outputs are
    those recorded in their run.json, are skipped; the others are run again, replacing their previous
    outputs. One study at a time writes into the -o folder, one run at a time into each session folder.
    """
    out_dir = output
    if scheduler and executor == "process":
        raise click.UsageError("--scheduler runs the study on a Dask cluster: drop --executor process")
    executor = executor or ("dask" if scheduler else "process")
    from ..batch import RunOptions, StudyProgress, discover_sessions, run_study
    from ..reports.i18n import default_lang

    kw = {"filters": tuple(filters)} if filters else {}
    opts = RunOptions(
        **kw,
        sweep=str(sweep) if sweep else None,
        pdf=not no_pdf,
        paper=paper,
        lang=lang or default_lang(),
        wait=wait,
        command=" ".join(["omotion", *sys.argv[1:]]),
    )
    quiet = bool((ctx.obj or {}).get("quiet"))
    state = StudyProgress(total=len(discover_sessions(study_dir, exclude=[out_dir])))
    last = [-math.inf]

    def on_done(done: int, n: int, res) -> None:
        state.total = n
        state.add(res)
        if not res.ok:
            log.error("%s failed: %s", res.input_name, res.error)
        now = time.monotonic()
        # at most a line a second (a study of up-to-date sessions would print thousands), and the last
        if not quiet and (now - last[0] >= PROGRESS_INTERVAL_S or done == n):
            last[0] = now
            click.echo(state.line(), err=True)

    result = run_study(
        study_dir,
        out_dir,
        jobs=jobs,
        executor=executor,
        scheduler=scheduler,
        options=opts,
        progress=on_done,
    )
    if as_json:
        echo_json(
            {
                "study_csv": str(result.study_csv),
                "study_html": str(result.study_html),
                "study_pdf": str(result.study_pdf) if result.study_pdf else None,
                "ok": result.n_ok,
                "failed": result.n_failed,
                "skipped": result.n_skipped,
                "elapsed_s": round(result.elapsed_s, 2),
                "setup_s": round(result.setup_s, 2),
                "report_s": round(result.report_s, 2),
                "started_s": result.started_s,
                "sessions_cpu_s": round(result.cpu_s, 2),
                "sessions": [
                    {
                        "input": s.input_name,
                        "status": s.status,
                        "skipped": s.skipped,
                        "verdict": s.verdict,
                        "error": s.error,
                        "elapsed_s": s.elapsed_s,
                        "cpu_s": s.cpu_s,
                        "started_s": s.started_s,
                        "ended_s": s.ended_s,
                        "worker_pid": s.worker_pid,
                    }
                    for s in result.sessions
                ],
            }
        )
    else:
        click.echo(
            f"{len(result.sessions)} sessions: {result.n_ok} ok ({result.n_skipped} up to date), "
            f"{result.n_failed} failed, in {result.elapsed_s:.1f} s"
        )
        for s in result.sessions:
            if not s.ok:
                click.echo(f"  FAILED {s.input_name}: {s.error}")
        click.echo(f"study table: {result.study_csv}")
        click.echo(f"study report: {result.study_html}")
        if result.study_pdf:
            click.echo(f"study report (PDF): {result.study_pdf}")
    if result.n_failed:
        ctx.exit(1)
