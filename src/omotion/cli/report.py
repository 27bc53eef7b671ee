"""``omotion report FUSED.mcap -o report.html [--pdf report.pdf]``: the clinician-facing session report."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from .common import echo_json, handle_errors
from .options import (
    json_option,
    lang_option,
    output_option,
    overwrite_option,
    paper_option,
    source_session_option,
)

log = logging.getLogger("omotion.report")


@click.command("report")
@click.argument("fused", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@output_option(
    folder=False, help="The HTML report to write (self-contained: figures inline, no external requests)."
)
@click.option(
    "--pdf",
    "pdf_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Also write the same content as PDF.",
)
@click.option(
    "--pdf-engine",
    type=click.Choice(["auto", "typst", "chromium", "matplotlib"]),
    default="auto",
    show_default=True,
    help="Kept for old scripts: every value typesets the PDF with Typst (no browser).",
)
@paper_option
@lang_option
@click.option(
    "--main-filter",
    metavar="NAME",
    help="The filter shown with its ±2σ bands, one of the file's filters "
    "[default: paper, else smoother, else the file's first].",
)
@source_session_option
@overwrite_option
@json_option
@handle_errors
def report(
    fused: Path,
    output: Path,
    pdf_path: Path | None,
    pdf_engine: str,
    paper: str,
    lang: str | None,
    main_filter: str | None,
    source_session: Path | None,
    overwrite: bool,
    as_json: bool,
) -> None:
    """Write the session report of FUSED (a fused.mcap from `omotion fuse` or `omotion run`).

    Header, calibration quality with its verdict, roll/pitch/yaw with ±2σ, the reference filter beside
    ours, range of motion and repetitions, errors against truth (when the session has truth) or between
    filters, quality flags, and a provenance appendix.
    """
    from .._io import refuse_input_overwrite  # hashlib, socket: not for --help

    refuse_input_overwrite([fused], [output, pdf_path])
    from ..reports.html import check_output, render_html, write_text_atomic
    from ..reports.i18n import default_lang
    from ..reports.pdf import write_pdf

    for p in (output, pdf_path):  # both checked before any work
        if p is not None:
            check_output(p, overwrite)
    from ..mcap._topics import META_SENSORS
    from ..mcap.reader import read_fused_header

    # summary and metadata: which kind of file, its report data (which checks every record it uses:
    # no data-section CRC pass here; any path that reads samples checks every CRC)
    head = read_fused_header(fused, data_section_crc=False)
    if head.meta.get(META_SENSORS, {}).get("sensors"):  # multi-sensor: the joints first, then each sensor
        from ..multirun import write_multi_report

        paths = write_multi_report(
            fused, output, pdf_path, main_filter=main_filter.strip() if main_filter else None,
            lang=lang or default_lang(), paper=paper, overwrite=overwrite,
        )  # fmt: skip
        if as_json:
            echo_json({"html": str(paths[0]), "pdf": [str(p) for p in paths[1:]], "pdf_engine": "typst"})
        else:
            click.echo("\n".join(str(p) for p in paths))
        return
    segment = None
    from ..mcap.segment import SEGMENT_PREFIX

    if any(ch.topic.startswith(SEGMENT_PREFIX) for ch in head.summary.channels.values()):
        from ..mcap.segment import read_segment_tracks  # --location's angles: their section first

        segment = next(iter(read_segment_tracks(fused).values()), None)
    from ..mcap.report_cache import MainFilterNotInFile, session_report

    try:  # from the fuse-time report data when valid, else from the samples (one owner of the choice)
        rep = session_report(
            fused, main_filter=main_filter, source_session=source_session, lang=lang or default_lang(),
            segment=segment, head=head,
        )  # fmt: skip
    except MainFilterNotInFile as exc:
        raise click.BadParameter(str(exc), param_hint="'--main-filter'") from exc
    html = render_html(rep)
    write_text_atomic(output, html, overwrite=overwrite)
    log.info("wrote %s", output)
    engine = None
    if pdf_path is not None:
        engine = write_pdf(rep, pdf_path, engine=pdf_engine, overwrite=overwrite, paper=paper)
        log.info("wrote %s (%s)", pdf_path, engine)
    if as_json:
        echo_json({"html": str(output), "pdf": str(pdf_path) if pdf_path else None, "pdf_engine": engine})
    else:
        click.echo(str(output))
        if pdf_path is not None:
            click.echo(str(pdf_path))
