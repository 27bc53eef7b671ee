"""``omotion fuse``: run orientation filters on a session and write ``fused.mcap``."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import click

from .common import echo_json, handle_errors, json_option, overwrite_option

log = logging.getLogger("omotion.fuse")


def parse_param_options(values: tuple[str, ...], filters: list[str]) -> dict[str, dict[str, Any]]:
    """``filter.key=value`` strings → ``{filter: {key: value}}`` (values parsed as JSON, else str)."""
    out: dict[str, dict[str, Any]] = {}
    for item in values:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise click.BadParameter(f"expected filter.key=value, found {item!r}", param_hint="--param")
        lhs, raw = item.split("=", 1)
        name, key = lhs.split(".", 1)
        if name not in filters:
            raise click.BadParameter(
                f"filter {name!r} is not among the filters run ({', '.join(filters)})", param_hint="--param"
            )
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.setdefault(name, {})[key] = value
    return out


@click.command("fuse")
@click.argument("session", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--calibration",
    "calibration_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="calibration.json (without it the magnetometer is used as recorded).",
)
@click.option(
    "--filter",
    "filter_names",
    default=None,
    help="Filter name(s), comma separated (default: smoother if available, else omotion).",
)
@click.option(
    "--param",
    "param_items",
    multiple=True,
    metavar="FILTER.KEY=VALUE",
    help="Override a filter parameter (repeatable).",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Output fused.mcap (required unless --list-filters).",
)
@click.option("--list-filters", is_flag=True, help="List the registered filters and exit.")
@overwrite_option
@json_option
@handle_errors
def fuse(
    session: Path,
    calibration_path: Path | None,
    filter_names: str | None,
    param_items: tuple[str, ...],
    output: Path | None,
    list_filters: bool,
    overwrite: bool,
    as_json: bool,
) -> None:
    """Estimate orientation for SESSION.mcap and write OUTPUT (raw, calibrated and /orientation/<filter>)."""
    from ..calibration.io import load_calibration
    from ..config import config_hashes
    from ..errors import OutputExistsError
    from ..fusion import api
    from ..fusion.base import registry
    from ..mcap import provenance as mcap_provenance
    from ..mcap import read_session, write_session

    if list_filters:
        for name, spec in sorted(registry().items()):
            click.echo(f"{name:14s} {spec.description}")
        return
    if output is None:
        raise click.UsageError("missing option -o/--output")
    names = [n.strip() for n in (filter_names or api.default_filter()).split(",") if n.strip()]
    if not names:
        raise click.BadParameter("no filter named", param_hint="--filter")
    params = parse_param_options(param_items, names)
    if output.exists() and not overwrite:
        raise OutputExistsError("output exists", where=str(output), expected="a new file or --overwrite")
    rec = read_session(session)
    cal = load_calibration(calibration_path) if calibration_path else None
    log.info("fusing %s (%d samples) with %s", session.name, len(rec), ", ".join(names))
    results = api.fuse(rec, cal, filter=names, params=params)
    provenance = {
        "command": "omotion fuse",
        "filters": names,
        "params": params,
        "calibration": calibration_path.name if calibration_path else None,
        "configs": config_hashes(),
    }
    path = write_session(
        rec,
        output,
        calibration=cal,
        orientations=list(results.values()),
        provenance=mcap_provenance(provenance),
        overwrite=overwrite,
    )
    summary = {
        "output": str(path),
        "samples": len(rec),
        "filters": names,
        "heading_available": {n: o.heading_available for n, o in results.items()},
    }
    if as_json:
        echo_json(summary)
    else:
        click.echo(f"wrote {path} ({len(rec)} samples; filters: {', '.join(names)})")
        for n, o in results.items():
            if not o.heading_available:
                click.echo(f"  {n}: no magnetometer, heading unavailable (6-D result)")
