"""``omotion fuse``: run orientation filters on a session and write ``fused.mcap``."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import click

from .common import echo_json, handle_errors
from .options import filter_option, json_option, list_filters_option, output_option, overwrite_option

log = logging.getLogger("omotion.fuse")


def parse_param_options(values: tuple[str, ...], filters: list[str]) -> dict[str, dict[str, Any]]:
    """``filter.key=value`` strings → ``{filter: {key: value}}`` (values parsed as JSON, else str)."""
    from ..fusion.base import canonical_name

    out: dict[str, dict[str, Any]] = {}
    for item in values:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise click.BadParameter(f"expected filter.key=value, found {item!r}", param_hint="--param")
        lhs, raw = item.split("=", 1)
        name, key = lhs.split(".", 1)
        name = canonical_name(name)  # a filter's old name (with a warning), as in --filter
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
@filter_option(
    help="Filter(s) to run, the first is the main one [default: smoother if available, else paper]."
)
@click.option(
    "--param",
    "param_items",
    multiple=True,
    metavar="FILTER.KEY=VALUE",
    help="Override a filter parameter (repeatable).",
)
@output_option(folder=False, help="The fused.mcap to write.")
@list_filters_option
@click.option(
    "--allow-other-device",
    is_flag=True,
    help="Use a calibration of another device (another serial, or none) anyway; recorded in the output.",
)
@overwrite_option
@json_option
@handle_errors
def fuse(
    session: Path,
    calibration_path: Path | None,
    filters: tuple[str, ...],
    param_items: tuple[str, ...],
    output: Path,
    allow_other_device: bool,
    overwrite: bool,
    as_json: bool,
) -> None:
    """Estimate orientation for SESSION.mcap and write OUTPUT (raw, calibrated and /orientation/<filter>)."""
    from .._io import refuse_input_overwrite  # hashlib, socket: not for --help

    refuse_input_overwrite([session, calibration_path], [output])
    from ..calibration.io import load_calibration
    from ..config import config_hashes
    from ..errors import OutputExistsError
    from ..fusion import api
    from ..mcap import provenance as mcap_provenance
    from ..mcap import read_session, write_session

    names = list(filters) or [api.default_filter()]  # validated and deduplicated by --filter
    params = parse_param_options(param_items, names)
    if output.exists() and not overwrite:
        raise OutputExistsError("output exists", where=str(output), expected="a new file or --overwrite")
    rec = read_session(session)
    cal = None
    if calibration_path:
        cal = load_calibration(calibration_path, require_device=not allow_other_device)
    if cal is not None and allow_other_device:
        from ..calibration.validate import allow_other_device as record_override

        cal = record_override(cal, rec, "omotion fuse --allow-other-device")
    log.info("fusing %s (%d samples) with %s", session.name, len(rec), ", ".join(names))
    # no --param: None, not {} (the library reads an empty mapping as ambiguous flat params)
    results = api.fuse(rec, cal, filter=names, params=params or None)
    provenance = {
        "command": "omotion fuse",
        "filters": names,
        "params": params,
        "calibration": calibration_path.name if calibration_path else None,
        **({"allow_other_device": True} if allow_other_device else {}),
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
