"""``omotion fuse``: run orientation filters on a session and write ``fused.mcap``.

A multi-sensor session is fused sensor by sensor, each with its own calibration
(``--calibration thigh=calibration.thigh.json``, or ``--calibration calibration.json`` for the
``calibration.<sensor>.json`` files beside it that ``omotion calibrate`` writes), into one multi-sensor
``fused.mcap`` (``/thigh/orientation/<filter>``, ...).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import click

from .common import echo_json, handle_errors
from .options import (
    filter_option,
    full_state_option,
    json_option,
    list_filters_option,
    location_option,
    output_option,
    overwrite_option,
    standalone_option,
)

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
    "calibration_items",
    multiple=True,
    metavar="[SENSOR=]FILE",
    help="calibration.json (without it the magnetometer is used as recorded). A multi-sensor session: "
    "SENSOR=FILE per sensor (repeatable), or FILE for the calibration.<sensor>.json files beside it.",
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
@click.option(
    "--joint",
    metavar="JOINT[:SIDE]",
    help="A multi-sensor session: also the joint's angles as /joint/JOINT/angles (knee: sensors thigh and "
    "shank; elbow: upper_arm and forearm; side right (default) or left), the joint calibration from the "
    "session's first seconds (a refusal exits 1 with its reasons) kept in the file's metadata.",
)
@click.option(
    "--no-mag", is_flag=True, help="With --joint: fuse without the magnetometers (heading from the hinge)."
)
@location_option(
    help="A one-sensor session: the sensor's body segment (thigh, shank, trunk, upper_arm, forearm) "
    "[default: the one the session's metadata names, if any]: /segment/SEGMENT/angles (x sagittal, y "
    "frontal, rad) with their 1-sigma, the segment calibration from the session's first seconds (a "
    "refusal exits 1 with its reasons) kept in the file's metadata.",
)
@standalone_option
@full_state_option
@overwrite_option
@json_option
@click.pass_context
@handle_errors
def fuse(
    ctx: click.Context,
    session: Path,
    calibration_items: tuple[str, ...],
    filters: tuple[str, ...],
    param_items: tuple[str, ...],
    output: Path,
    allow_other_device: bool,
    joint: str | None,
    no_mag: bool,
    location: str | None,
    standalone: bool,
    full_state: bool,
    overwrite: bool,
    as_json: bool,
) -> None:
    """Estimate orientation for SESSION.mcap and write OUTPUT (/orientation/<filter>, the calibration).

    OUTPUT references SESSION for the raw topics (its relative path and sha256 are recorded; readers
    find it beside OUTPUT, or take `--session PATH`, and refuse a different file): keep the two
    together, or write a self-contained file with --standalone. Only the main (first) filter's
    /state topic is written unless --full-state. A multi-sensor session is always written
    self-contained, with every state.
    """
    from .._io import refuse_input_overwrite  # hashlib, socket: not for --help
    from .calibrate import multi_sensor_names

    sensors = multi_sensor_names(session)
    if (joint is not None or no_mag) and not sensors:
        raise click.UsageError(
            "--joint and --no-mag need a multi-sensor session (omotion ingest --sensor ...)"
        )
    if no_mag and joint is None:
        raise click.UsageError("--no-mag goes with --joint (the hinge gives the headings)")
    if location is not None and sensors:
        raise click.UsageError(
            "--location names one sensor's segment: a multi-sensor session's are its sensor names"
        )
    if sensors:
        _fuse_sensors(
            ctx,
            session,
            sensors,
            calibration_items,
            filters,
            param_items,
            output,
            allow_other_device,
            overwrite,
            as_json,
            joint,
            no_mag,
        )
        return
    if len(calibration_items) > 1 or any("=" in c for c in calibration_items):
        raise click.BadParameter(
            "a one-sensor session takes one calibration file (SENSOR=FILE is for multi-sensor sessions)",
            param_hint="--calibration",
        )
    calibration_path = (
        click.Path(exists=True, dir_okay=False, path_type=Path).convert(calibration_items[0], None, ctx)
        if calibration_items
        else None
    )
    refuse_input_overwrite([session, calibration_path], [output])
    from ..calibration.io import load_calibration
    from ..config import config_hashes
    from ..errors import OutputExistsError
    from ..fusion import api
    from ..mcap import provenance as mcap_provenance
    from ..mcap import read_session
    from ..segmentrun import SegmentStep, plan_segment, segment_manifest

    names = list(filters) or [api.default_filter()]  # validated and deduplicated by --filter
    params = parse_param_options(param_items, names)
    if output.exists() and not overwrite:
        raise OutputExistsError("output exists", where=str(output), expected="a new file or --overwrite")
    rec = read_session(session)
    segment, segment_note = plan_segment(rec, location)  # refused here, before the output is written
    if segment_note:
        log.warning("%s", segment_note)
    cal = None
    if calibration_path:
        cal = load_calibration(calibration_path, require_device=not allow_other_device)
    if cal is not None and allow_other_device:
        from ..calibration.validate import allow_other_device as record_override

        cal = record_override(cal, rec, "omotion fuse --allow-other-device")
    log.info("fusing %s (%d samples) with %s", session.name, len(rec), ", ".join(names))
    provenance = {
        "command": "omotion fuse",
        "filters": names,
        "params": params,
        "calibration": calibration_path.name if calibration_path else None,
        **({"allow_other_device": True} if allow_other_device else {}),
        **({"location": segment.segment} if segment else {}),
        "configs": config_hashes(),
    }
    # each filter written as it finishes (by reference); no --param: None, not {} (the library reads
    # an empty mapping as ambiguous flat params)
    segment_step = SegmentStep(segment, None)  # the main filter's segment angles (--location)
    done = api.fuse_to_file(
        rec,
        output,
        calibration=cal,
        filters=names,
        params=params or None,
        source_session=None if standalone else session,
        full_state=full_state,
        provenance=mcap_provenance(provenance),
        overwrite=overwrite,
        on_main=segment_step if segment is not None else None,  # else the main filter in blocks too
        keep_estimates=False,  # what is printed needs each filter's heading_available only
    )
    path, heading = done.path, done.heading_available
    seg = segment_step.result  # None without a location
    summary = {
        "output": str(path),
        "session": None if standalone else session.name,
        "samples": len(rec),
        "filters": names,
        "heading_available": heading,
    }
    if seg is not None:
        summary["segment"] = segment_manifest(seg)
    if as_json:
        echo_json(summary)
    else:
        click.echo(f"wrote {path} ({len(rec)} samples; filters: {', '.join(names)})")
        if seg is not None:
            g = summary["segment"]
            click.echo(
                f"  {g['segment']}: {g['sagittal']} {g['sagittal_min_deg']:.1f} to "
                f"{g['sagittal_max_deg']:.1f} deg; {g['topic']}"
            )
        for n, available in heading.items():
            if not available:
                click.echo(f"  {n}: no magnetometer, heading unavailable (6-D result)")


def _sensor_calibrations(
    ctx: click.Context, items: tuple[str, ...], sensors: tuple[str, ...]
) -> dict[str, Path | None]:
    """Sensor → calibration file of ``--calibration`` values for a multi-sensor session."""
    from .calibrate import per_sensor_path

    out: dict[str, Path | None] = dict.fromkeys(sensors)
    path_type = click.Path(exists=True, dir_okay=False, path_type=Path)
    plain = [c for c in items if "=" not in c]
    if plain and (len(plain) > 1 or len(items) > 1):
        raise click.BadParameter(
            "give one FILE (its calibration.<sensor>.json siblings are used) or SENSOR=FILE options",
            param_hint="--calibration",
        )
    if plain:
        base = Path(plain[0])
        for name in sensors:
            out[name] = path_type.convert(str(per_sensor_path(base, name)), None, ctx)
        return out
    for item in items:
        name, _, path = item.partition("=")
        if name not in out:
            raise click.BadParameter(
                f"sensor {name!r} is not in the session ({', '.join(sensors)})", param_hint="--calibration"
            )
        if out[name] is not None:
            raise click.BadParameter(f"sensor {name!r} is given twice", param_hint="--calibration")
        out[name] = path_type.convert(path, None, ctx)
    return out


def _fuse_sensors(
    ctx: click.Context,
    session: Path,
    sensors: tuple[str, ...],
    calibration_items: tuple[str, ...],
    filters: tuple[str, ...],
    param_items: tuple[str, ...],
    output: Path,
    allow_other_device: bool,
    overwrite: bool,
    as_json: bool,
    joint: str | None = None,
    no_mag: bool = False,
) -> None:
    """Every sensor of a multi-sensor session, each with its own calibration, into one fused MCAP;
    with ``joint`` its angles too (:mod:`omotion.jointrun`).
    """
    from .._io import refuse_input_overwrite
    from ..calibration.io import load_calibration
    from ..config import config_hashes
    from ..errors import OutputExistsError
    from ..fusion import api
    from ..mcap import provenance as mcap_provenance
    from ..mcap import read_multi_session, write_multi_session

    cal_paths = _sensor_calibrations(ctx, calibration_items, sensors)
    refuse_input_overwrite([session, *cal_paths.values()], [output])
    names = list(filters) or [api.default_filter()]
    params = parse_param_options(param_items, names)
    if output.exists() and not overwrite:
        raise OutputExistsError("output exists", where=str(output), expected="a new file or --overwrite")
    req = None
    cal_errors: dict[str, str] = {}
    if joint is not None:
        from ..jointrun import parse_joint, require_sensors

        req = parse_joint(joint)
        require_sensors(req, sensors)
        cal_errors = {s: "no --calibration given" for s in (req.proximal, req.distal) if cal_paths[s] is None}
    ms = read_multi_session(session)
    recs = {n: ms.recording(n) for n in sensors}
    joint_cal = None
    if req is not None:
        from ..jointrun import calibrate_session_joint

        joint_cal = calibrate_session_joint(req, recs)
    cals = {}
    for sensor in sensors:
        cal = None
        if cal_paths[sensor] is not None:
            cal = load_calibration(cal_paths[sensor], require_device=not allow_other_device)
        if cal is not None and allow_other_device:
            from ..calibration.validate import allow_other_device as record_override

            cal = record_override(cal, recs[sensor], "omotion fuse --allow-other-device")
        cals[sensor] = cal

    def fuse_one(sensor: str, rec: Any) -> dict[str, Any]:
        if cals[sensor] is None and rec.mag is not None:
            log.warning("sensor %s: no calibration given, the magnetometer is used as recorded", sensor)
        log.info("fusing sensor %s (%d samples) with %s", sensor, len(rec), ", ".join(names))
        return api.fuse(rec, cals[sensor], filter=names, params=params or None)

    from ..jointrun import fuse_for_joint

    jf = fuse_for_joint(req, recs, fuse_one, no_mag=no_mag, cal_errors=cal_errors)
    recs, results, auto_reason = jf.recordings, jf.orientations, jf.no_mag_reason
    no_mag = no_mag or bool(auto_reason)
    tracks = []
    jres = None
    if req is not None:
        from ..jointrun import compute_joint, joint_track

        main = {n: r[names[0]] for n, r in results.items()}
        jres = compute_joint(req, joint_cal, main, no_mag=no_mag, no_mag_reason=auto_reason)
        tracks.append(joint_track(jres))
    provenance = {
        "command": "omotion fuse",
        "filters": names,
        "params": params,
        **({"joint": f"{req.joint}:{req.side}", "no_mag": no_mag} if req is not None else {}),
        "calibration": {n: (p.name if p else None) for n, p in cal_paths.items()},
        **({"allow_other_device": True} if allow_other_device else {}),
        "configs": config_hashes(),
    }
    path = write_multi_session(
        recs,
        output,
        session=ms.session,
        alignment=ms.alignment,
        calibrations=cals,
        orientations={n: list(r.values()) for n, r in results.items()},
        provenance=mcap_provenance(provenance),
        overwrite=overwrite,
        joints=tracks,
    )
    summary = {
        "output": str(path),
        "session": ms.session,
        "sensors": {
            n: {
                "samples": len(ms.recording(n)),
                "calibration": cal_paths[n].name if cal_paths[n] else None,
                "heading_available": {f: o.heading_available for f, o in results[n].items()},
            }
            for n in sensors
        },
        "filters": names,
    }
    if jres is not None:
        import numpy as np

        g = jres.calibration.gate
        fl = jres.angles.angles_deg[:, 0]
        summary["joint"] = {
            "joint": req.joint,
            "side": req.side,
            "no_mag": no_mag,
            "no_mag_reason": auto_reason,
            "verdict": g.verdict,
            "reasons": list(g.reasons),
            "topic": f"/joint/{req.joint}/angles",
            "flexion_min_deg": float(np.nanmin(fl)),
            "flexion_max_deg": float(np.nanmax(fl)),
        }
    if as_json:
        echo_json(summary)
        return
    click.echo(f"wrote {path} ({len(sensors)} sensors: {', '.join(sensors)}; filters: {', '.join(names)})")
    if "joint" in summary:
        j = summary["joint"]
        click.echo(
            f"  {j['joint']} ({j['side']}): calibration {j['verdict']}"
            + (f" ({'; '.join(j['reasons'])})" if j["reasons"] else "")
            + f"; flexion {j['flexion_min_deg']:.1f} to {j['flexion_max_deg']:.1f} deg; {j['topic']}"
        )
        if j["no_mag_reason"]:
            click.echo(f"  {j['joint']}: heading from the hinge (automatic --no-mag): {j['no_mag_reason']}")
    for n in sensors:
        for f, o in results[n].items():
            if not o.heading_available:
                click.echo(f"  {n}/{f}: no magnetometer, heading unavailable (6-D result)")
