"""``omotion record``: live logging from the device into crash-safe MCAP plus a raw journal."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

import click

from .common import OmotionClickError, echo_json, handle_errors, json_option, overwrite_option
from .options import output_option

#: Exit codes: 0 a clean stop (Ctrl-C, SIGTERM, --duration); 1 an error (the message says; a full disk
#: leaves recoverable files); 3 unfinished files of an interrupted run were finished (what was lost is
#: printed; nothing recorded: run again); 4 the source stayed away longer than --reconnect-timeout
#: (the files are complete).
EXIT_RECOVERED_LOSS = 3
EXIT_SOURCE_LOST = 4


def _positive_option(name: str, dest: str, help: str):  # noqa: A002 - click's own word
    """An optional number > 0 (default: not given)."""
    return click.option(name, dest, type=click.FloatRange(min=0, min_open=True), default=None, help=help)


@click.command("record")
@click.argument("source")
@output_option(
    folder=True,
    old=("--out",),
    help="Output folder: <session>.mcap and the journal <session>.raw.txt (created).",
)
@click.option("--baud", type=int, default=115200, show_default=True, help="Serial baud rate.")
@_positive_option("--duration", "duration_s", "Stop after this many seconds of samples.")
@_positive_option("--split", "split_s", "Start a new segment file every this many seconds of samples.")
@click.option(
    "--session", default=None, help="Session name (file stem) [default: the device's, else rec-<UTC>]."
)
@click.option("--profile", default=None, help="Device profile (name or TOML) [default: o-motion].")
@_positive_option(
    "--sample-rate",
    "sample_rate_hz",
    "Nominal sample rate, Hz, for a device that does not say (must agree with its header).",
)
@click.option(
    "--columns",
    default=None,
    help="Comma-separated column names of a stream without a column row [default: from the profile "
    "and the field count].",
)
@click.option(
    "--reconnect-timeout",
    "reconnect_timeout_s",
    type=click.FloatRange(min=0),
    default=60.0,
    show_default=True,
    help="Seconds to keep retrying a lost source.",
)
@click.option(
    "--live",
    default=None,
    metavar="[HOST:]PORT",
    help="Serve a live Foxglove WebSocket view (foxglove-sdk) on this port.",
)
@click.option(
    "--filter",
    "filter_name",
    default="madgwick",
    show_default=True,
    help="Online filter of the live view's /orientation/<filter>.",
)
@overwrite_option
@json_option
@click.option("-q", "--quiet", "quiet", is_flag=True, help="No status line on stderr.")
@handle_errors
def record(
    source,
    output,
    baud,
    duration_s,
    split_s,
    session,
    profile,
    sample_rate_hz,
    columns,
    reconnect_timeout_s,
    live,
    filter_name,
    overwrite,
    as_json,
    quiet,
) -> None:
    """Record SOURCE (a serial port, tcp://HOST:PORT, udp://[HOST]:PORT or a pyserial URL) to the folder -o.

    Writes <session>.mcap (the layout `omotion ingest` writes) and <session>.raw.txt, a journal of the
    lines received that `omotion ingest` reads to the same samples. Crash-safe: the journal is fsynced
    every 0.5 s, the MCAP flushed every 0.7 s; after a crash, run the same command again (or `omotion
    recover`) to finish the unfinished file. Stops cleanly on Ctrl-C / SIGTERM and after --duration.
    Exit codes: 0 clean stop, 1 error, 3 an interrupted recording's files finished, 4 source lost.
    """
    from ..record.recorder import Recorder, RecordError, RecordOptions
    from ..record.recover import finish_unfinished

    out_dir = output
    quiet = quiet or bool((click.get_current_context().find_root().obj or {}).get("quiet"))
    if out_dir.exists():
        finished = finish_unfinished(out_dir)
        if finished:
            if as_json:
                echo_json({"recovered": finished})
            for f in finished:
                src = {
                    "journal": f"from its journal {Path(f['journal']).name}",
                    "mcap": "from its flushed chunks",
                    "nothing": "nothing recoverable",
                }[f["finished_from"]]
                click.echo(
                    f"finished {Path(f['partial']).name} -> {f['mcap']} {src}: {f['samples']} samples "
                    f"(flushed MCAP chunks held {f['mcap_samples']}); lost: the recording's end (QC record, "
                    "recorder metadata) and what arrived after the journal's last write (at most 0.1 s)"
                    + (f"; journal unreadable: {f['journal_error']}" if f["journal_error"] else ""),
                    err=True,
                )
            click.echo("unfinished files of an earlier run were finished; run again to record", err=True)
            sys.exit(EXIT_RECOVERED_LOSS)  # an interrupted recording: at least its end and QC record are lost
    opts = RecordOptions(
        out_dir=out_dir,
        session=session,
        profile=profile,
        sample_rate_hz=sample_rate_hz,
        duration_s=duration_s,
        split_s=split_s,
        reconnect_timeout_s=reconnect_timeout_s,
        baud=baud,
        columns=tuple(c.strip() for c in columns.split(",")) if columns else None,
        overwrite=overwrite,
    )
    tty = sys.stderr.isatty()

    def status(line: str) -> None:
        click.echo(("\r" + line + "\x1b[K") if tty else line, err=True, nl=not tty)

    view = None
    if live is not None:
        from ..record.live import LiveView, parse_live

        host, port = parse_live(live)
        view = LiveView(host, port, filter_name=filter_name)
        click.echo(
            f"live view: ws://{host}:{view.port} (Foxglove: open a WebSocket connection); topics "
            + ", ".join(view.topics),
            err=True,
        )
    rec = Recorder(source, opts, status=None if quiet else status, on_block=view.submit if view else None)

    def on_signal(signum, _frame) -> None:
        rec.stop(f"signal {signal.Signals(signum).name}")

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        summary = rec.run()
    except RecordError as exc:
        if "reconnect timeout" in str(exc):
            if not quiet:
                click.echo("", err=True)
            click.echo(f"Error: {exc}", err=True)
            click.echo(f"recording stopped: {rec.total_samples} samples kept in complete files", err=True)
            if as_json:
                echo_json(rec.summary().to_dict())
            sys.exit(EXIT_SOURCE_LOST)
        raise OmotionClickError(str(exc)) from exc
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if view is not None:
            view.close()
    if tty and not quiet:
        click.echo("", err=True)
    if as_json:
        echo_json(summary.to_dict())
    else:
        for s in summary.segments:
            click.echo(
                f"wrote {s.mcap} and {Path(s.journal).name} ({s.samples} samples; end: {s.reason_end})"
            )
