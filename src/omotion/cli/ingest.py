"""``omotion ingest RAW... -o OUT_DIR``: raw exports (or BROAD trials) to one ``<session>.mcap`` each."""

from __future__ import annotations

import dataclasses
import logging
import re
import sys
from pathlib import Path
from typing import Any

import click

from ..errors import OmotionError
from ..ingest.profiles import known_units
from .common import echo_json, handle_errors, json_option, overwrite_option, progress

log = logging.getLogger("omotion.ingest")

_FORMATS = {"omotion": "o-motion", "generic": "generic-csv", "broad": None}


def _safe_stem(session: str) -> str:
    """A file name stem from a session name: no path separators, control or reserved characters."""
    s = re.sub(r'[\\/\x00-\x1f:*?"<>|]', "_", session).strip(" .")
    return s or "session"


def _read_one(path: Path, fmt: str, profile: str | None, strict: bool, options: dict[str, Any]):
    from ..ingest import read_raw

    if fmt == "broad":
        from ..ingest.broad import read_broad

        rec = read_broad(path)
    else:
        rec = read_raw(path, profile or _FORMATS[fmt], strict=strict, **options)
    # the simulator writes the known truth beside the raw export
    from ..ingest import simulator

    sidecar = simulator.truth_path(path)
    if rec.truth is None and sidecar.is_file():
        rec = dataclasses.replace(rec, truth=simulator.load_truth(sidecar, rec))
    return rec


@click.command("ingest")
@click.argument("raw", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--out-dir",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Folder for the <session>.mcap files (created if missing).",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(list(_FORMATS)),
    default="omotion",
    show_default=True,
    help="omotion: the O-Motion export; generic: other CSV via a profile; broad: BROAD HDF5 trials.",
)
@click.option("--profile", help="Device profile name (configs/devices/<name>.toml) or TOML path.")
@click.option(
    "--acc-unit",
    type=click.Choice(known_units("acc"), case_sensitive=False),
    help="Accelerometer unit (must agree with the file's header if it has one).",
)
@click.option(
    "--gyr-unit", type=click.Choice(known_units("gyr"), case_sensitive=False), help="Gyroscope unit."
)
@click.option(
    "--mag-unit",
    type=click.Choice(known_units("mag"), case_sensitive=False),
    help="Magnetometer unit.",
)
@click.option("--acc-lsb-per-g", type=float, help="Accelerometer counts per g (with --acc-unit lsb).")
@click.option("--gyr-lsb-per-dps", type=float, help="Gyroscope counts per °/s (with --gyr-unit lsb).")
@click.option("--mag-lsb-per-ut", type=float, help="Magnetometer counts per µT (with --mag-unit lsb).")
@click.option("--sample-rate-hz", type=float, help="Nominal rate, checked against the timestamps.")
@click.option("--start-time", help="ISO 8601 start time, for files without one in the header.")
@click.option("--strict", is_flag=True, help="Fail instead of repairing or skipping any row.")
@overwrite_option
@json_option
@click.pass_context
@handle_errors
def ingest(
    ctx: click.Context,
    raw: tuple[Path, ...],
    out_dir: Path,
    fmt: str,
    profile: str | None,
    acc_unit: str | None,
    gyr_unit: str | None,
    mag_unit: str | None,
    acc_lsb_per_g: float | None,
    gyr_lsb_per_dps: float | None,
    mag_lsb_per_ut: float | None,
    sample_rate_hz: float | None,
    start_time: str | None,
    strict: bool,
    overwrite: bool,
    as_json: bool,
) -> None:
    """Read raw recordings RAW... and write one <session>.mcap per input into OUT_DIR.

    The raw files are never modified. A sidecar <stem>.truth.npz beside a raw file (written by
    `omotion simulate`) is attached as the session's truth. Every repaired or skipped row is
    recorded in the session's QC metadata (see `omotion info`). A failed input is reported and the
    other inputs are still ingested; the exit code is then 1.
    """
    options = {
        "acc_unit": acc_unit,
        "gyr_unit": gyr_unit,
        "mag_unit": mag_unit,
        "acc_lsb_per_g": acc_lsb_per_g,
        "gyr_lsb_per_dps": gyr_lsb_per_dps,
        "mag_lsb_per_ut": mag_lsb_per_ut,
        "sample_rate_hz": sample_rate_hz,
        "start_time": start_time,
    }
    options = {k: v for k, v in options.items() if v is not None}
    if fmt == "broad" and (profile or options or strict):
        raise click.UsageError(
            "--format broad takes no --profile, unit, rate, start-time or --strict options"
        )
    if out_dir.exists() and not out_dir.is_dir():
        raise click.BadParameter(f"{out_dir} exists and is not a folder", param_hint="-o/--out-dir")
    from ..mcap import provenance, write_session

    out_dir.mkdir(parents=True, exist_ok=True)
    quiet = bool((ctx.obj or {}).get("quiet"))
    results: list[dict[str, Any]] = []
    written: dict[Path, str] = {}
    failed = 0
    with progress(raw, label="ingest", length=len(raw), quiet=quiet) as bar:
        for path in bar:
            entry: dict[str, Any] = {"input": path.name}
            try:
                rec = _read_one(path, fmt, profile, strict, options)
                out = out_dir / f"{_safe_stem(rec.info.session)}.mcap"
                if out in written:
                    raise OmotionError(
                        f"session {rec.info.session!r} was already written from {written[out]} in this run",
                        where=path.name,
                        expected="a distinct session name per input",
                    )
                write_session(rec, out, provenance=provenance(argv=sys.argv), overwrite=overwrite)
                written[out] = path.name
                entry.update(
                    session=rec.info.session,
                    output=str(out),
                    samples=len(rec),
                    rate_hz=rec.info.measured_rate_hz,
                    duration_s=rec.duration_s,
                    findings=len(rec.qc.findings),
                    rows_skipped=rec.qc.rows_skipped,
                    truth=rec.truth is not None,
                )
                if not as_json:
                    nf, ns = len(rec.qc.findings), rec.qc.rows_skipped
                    click.echo(
                        f"{rec.info.session}: {len(rec)} samples, {rec.info.measured_rate_hz:.6g} Hz, "
                        f"{rec.duration_s:.1f} s, {nf} finding{'s' if nf != 1 else ''} "
                        f"({ns} row{'s' if ns != 1 else ''} skipped) -> {out}"
                    )
            except OmotionError as exc:
                failed += 1
                entry["error"] = str(exc)
                click.echo(f"Error: {exc}", err=True)
            results.append(entry)
    if as_json:
        echo_json({"outputs": results, "failed": failed})
    if failed:
        log.error("%d of %d inputs failed", failed, len(raw))
        ctx.exit(1)
