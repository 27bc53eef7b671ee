"""``omotion simulate``: seeded O-Motion sessions with known truth, written as raw exports."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import click

from ..errors import OutputExistsError
from .common import echo_json, handle_errors, progress
from .options import LazyChoice, json_option, output_option, overwrite_option

log = logging.getLogger(__name__)


def _motions() -> dict[str, str]:
    from ..simulation import MOTIONS  # imports numpy: only when a value is checked, not for --help

    return MOTIONS


def _variants() -> list[str]:
    from ..simulation import VARIANT_SPECS

    return list(VARIANT_SPECS)


@click.command("simulate")
@click.option("--motion", type=LazyChoice(_motions, "MOTION"), help="Motion to simulate (see --list).")
@click.option("--list", "list_motions", is_flag=True, help="List the motions with descriptions and exit.")
@click.option(
    "--duration",
    "duration_s",
    type=float,
    default=None,
    help="Length in seconds [default: the motion's own].",
)
@click.option(
    "--rate",
    "rate_hz",
    type=float,
    default=100.0,
    show_default=True,
    help="Accelerometer/gyroscope sample rate, Hz.",
)
@click.option(
    "--mag-rate",
    "mag_rate_hz",
    type=float,
    default=None,
    help="Magnetometer rate, Hz (an integer divisor of --rate) [default: --rate].",
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help="Random seed.")
@click.option(
    "--device-seed",
    type=click.IntRange(min=0),
    default=None,
    help="Seed of the device's own errors (iron, biases): sessions sharing it come from one "
    "device [default: --seed].",
)
@click.option(
    "--sensor",
    default="typical",
    show_default=True,
    help="Sensor error model: ideal, typical, or a TOML file of SensorModel keys.",
)
@click.option(
    "--variant",
    "variants",
    multiple=True,
    type=LazyChoice(_variants, "VARIANT"),
    help="Raw-export variant to write (repeatable; a wrong name lists them) [default: default].",
)
@click.option("--all-variants", is_flag=True, help="Write one file per variant.")
@click.option(
    "--disturbances",
    type=click.Choice(["none", "auto"]),
    default="none",
    show_default=True,
    help="Magnetic disturbance episodes.",
)
@click.option("--no-linear-acc", is_flag=True, help="Gravity only in the accelerometer.")
@click.option("--field-ut", type=float, default=48.0, show_default=True, help="Geomagnetic field, µT.")
@click.option("--dip-deg", type=float, default=60.0, show_default=True, help="Geomagnetic dip, degrees.")
@click.option("--session", default=None, help="Session id [default: SUBJECT-MOTION].")
@click.option("--subject", default="SIM01", show_default=True, help="Subject pseudonym.")
@output_option(
    folder=True,
    required=False,
    old=("--out",),
    help="Folder for the raw exports and their truth sidecars (created if missing); "
    "required unless --list or --serve.",
)
@click.option(
    "--serve",
    default=None,
    help="Stream the session as the device would instead: tcp://HOST:PORT "
    "or pty (prints the pseudo-terminal's path).",
)
@click.option(
    "--speed", type=float, default=1.0, show_default=True, help="--serve: session seconds per second."
)
@click.option(
    "--faults", default=None, help="--serve: drop,garbage,disconnect,restart,wrap,noheader,drift=300ppm."
)
@overwrite_option
@json_option
@handle_errors
def simulate(
    motion,
    list_motions,
    duration_s,
    rate_hz,
    mag_rate_hz,
    seed,
    device_seed,
    sensor,
    variants,
    all_variants,
    disturbances,
    no_linear_acc,
    field_ut,
    dip_deg,
    session,
    subject,
    output,
    serve,
    speed,
    faults,
    overwrite,
    as_json,
) -> None:
    """Simulate an O-Motion session with known truth and write it as raw export(s).

    Each raw file (``<session>.txt``, or ``<session>-<variant>.txt`` when variants are chosen) gets a
    ``<stem>.truth.npz`` sidecar: the true orientation, movement mask and sensor errors.
    """
    if list_motions:
        from ..simulation import MOTIONS

        if as_json:
            echo_json(MOTIONS)
        else:
            width = max(map(len, MOTIONS))
            for name, desc in MOTIONS.items():
                click.echo(f"{name:<{width}}  {desc}")
        return
    if motion is None:
        raise click.UsageError("missing option --motion (or --list)")
    if serve is not None:
        from ..record.emulator import serve_cli

        return serve_cli(
            serve,
            motion=motion,
            duration_s=duration_s,
            rate_hz=rate_hz,
            seed=seed,
            speed=speed,
            faults=faults,
            session=session,
            as_json=as_json,
        )
    if output is None:
        raise click.UsageError("Missing option '-o' / '--output' (or --list, --serve).")
    out_dir = output
    if all_variants and variants:
        raise click.UsageError("--variant and --all-variants are exclusive")

    from ..ingest.rawwrite import write_raw
    from ..simulation import VARIANT_SPECS, VARIANTS, save_truth, sensor_from_option, truth_path
    from ..simulation import simulate as simulate_session

    names = list(VARIANT_SPECS) if all_variants else list(dict.fromkeys(variants or ("default",)))
    model = sensor_from_option(sensor)
    rec = simulate_session(
        motion,
        duration_s=duration_s,
        sample_rate_hz=rate_hz,
        seed=seed,
        sensor=model,
        mag_rate_hz=mag_rate_hz,
        field_ut=field_ut,
        dip_deg=dip_deg,
        disturbances=None if disturbances == "none" else "auto",
        linear_acc=not no_linear_acc,
        session=session,
        subject=subject,
        device_seed=device_seed,
    )
    base = rec.info.session
    plan = []
    for name in names:
        sid = base if names == ["default"] else f"{base}-{name}"
        raw = out_dir / f"{sid}.txt"
        plan.append((name, sid, raw, truth_path(raw)))
    if not overwrite:
        for _, _, raw, tp in plan:
            for p in (raw, tp):
                if p.exists():
                    raise OutputExistsError("output exists (use --overwrite)", where=str(p))
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    quiet = bool((click.get_current_context().find_root().obj or {}).get("quiet"))
    with progress(plan, label="writing raw exports", quiet=quiet or len(plan) == 1) as bar:
        for name, sid, raw, _ in bar:
            r = dataclasses.replace(rec, info=dataclasses.replace(rec.info, session=sid))
            write_raw(r, raw, VARIANTS[name], overwrite=overwrite)
            tp = save_truth(r, raw, overwrite=overwrite)
            log.info("wrote %s and %s", raw, tp)
            written.append(
                {
                    "variant": name,
                    "session": sid,
                    "raw": str(raw),
                    "truth": str(tp),
                    "samples": len(r),
                    "duration_s": round(r.duration_s, 6),
                    "motion": motion,
                    "seed": seed,
                    "sensor": model.name,
                }
            )
    if as_json:
        echo_json(written)
    else:
        for w in written:
            click.echo(
                f"wrote {w['raw']} ({w['variant']}, {w['samples']} samples, {w['duration_s']:.2f} s) "
                f"+ {Path(w['truth']).name}"
            )
