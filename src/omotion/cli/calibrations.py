"""``omotion calibrations list|show|check``: the device calibration store
(:mod:`omotion.calibration.store`).
"""

from __future__ import annotations

from pathlib import Path

import click

from .common import echo_json, handle_errors, json_option

_store_option = click.option(
    "--store",
    "store",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Store folder (default: $OMOTION_CALIBRATION_STORE, else ~/.local/share/omotion/calibrations).",
)


@click.group("calibrations")
def calibrations() -> None:
    """The device calibration store: calibrations filed per device serial."""


@calibrations.command("list")
@click.argument("serial")
@_store_option
@json_option
@handle_errors
def list_cmd(serial: str, store: Path | None, as_json: bool) -> None:
    """List SERIAL's filed calibrations, oldest first."""
    from ..calibration.store import list_calibrations, store_root

    entries = list_calibrations(serial, store)
    if as_json:
        echo_json([e.summary() for e in entries])
        return
    if not entries:
        click.echo(f"no calibration filed for {serial} in {store_root(store)}")
        return
    for e in entries:
        s = e.summary()
        click.echo(
            f"{s['id']}  {s['verdict']:4s}  {s['method']:9s} B {s['field_ut']:.2f} µT  "
            f"session {s['session']} ({s['start_time_utc'] or 'undated'})"
        )


@calibrations.command("show")
@click.argument("serial")
@click.argument("ident", default="latest", required=False)
@_store_option
@json_option
@handle_errors
def show_cmd(serial: str, ident: str, store: Path | None, as_json: bool) -> None:
    """Show one filed calibration of SERIAL (IDENT from `list`, default: the latest passing one)."""
    from ..calibration.store import get_calibration
    from .calibrate import summary_lines

    e = get_calibration(serial, ident, store)
    if as_json:
        echo_json({**e.summary(), "calibration": e.calibration.to_dict()})
        return
    click.echo(f"{e.id}: {e.path}")
    for line in summary_lines(e.calibration, e.calibration.provenance.get("method_requested", "")):
        click.echo(line)


@calibrations.command("check")
@click.argument("serial")
@click.argument("session", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--id", "ident", default="latest", show_default=True, help="Which filed calibration.")
@_store_option
@json_option
@handle_errors
def check_cmd(serial: str, session: Path, ident: str, store: Path | None, as_json: bool) -> None:
    """Check whether SERIAL's filed calibration still fits SESSION (field norm and dip); exit 1 when not."""
    from ..calibration import load_params
    from ..calibration.store import check_stored, get_calibration
    from ..errors import CalibrationError
    from ..ingest import open_recording

    e = get_calibration(serial, ident, store)
    rec = open_recording(session)
    rec_serial = str(rec.info.serial or "").strip()
    if rec_serial and rec_serial != serial:
        raise CalibrationError(
            "the session is of another device",
            where=str(session),
            expected=f"serial {serial}",
            found=f"serial {rec_serial}",
        )
    c = check_stored(rec, e.calibration, load_params())
    if as_json:
        echo_json({"id": e.id, **c.to_dict()})
    else:
        click.echo(
            f"{e.id} on {rec.info.session or session.name}: {'fits' if c.fits else 'REFUSED'}: {c.reason}"
        )
    if not c.fits:
        raise CalibrationError(f"stored calibration {e.id} refused: {c.reason}", where=str(session))
