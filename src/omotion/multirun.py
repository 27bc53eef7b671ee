"""``omotion run --sensor thigh=A.txt --sensor shank=B.txt -o OUT``: every stage for a multi-sensor session.

The per-recording functions of the one-sensor pipeline (:mod:`omotion.batch`), looped over the
sensors: the sensors are opened and their clocks aligned (:func:`omotion.ingest.open_sensors`), then

* ``session.mcap``: the multi-sensor session (:func:`omotion.mcap.write_multi_session`);
* ``calibration.<sensor>.json``: each sensor's calibration (device store, validated), or the reason
  it has none (its orientation then uses the magnetometer as recorded, as ``omotion run`` does);
* ``fused.mcap``: every sensor's orientations (``/<sensor>/orientation/<filter>``);
* ``report.html``: one section per sensor (each the one-sensor report of that sensor) after the
  session's clock alignment; ``report.<sensor>.pdf`` per sensor unless ``pdf=False``;
* ``run.json``: the inputs' sha256, the alignment, the outputs' sha256 and the status.

With ``joint`` (``knee``, ``elbow:left``; :mod:`omotion.jointrun`): the joint calibration from the
session's first seconds (refused before any output is written when it fails), ``joint.<name>.json``,
``joint_<name>.csv``, the ``/joint/<name>/angles`` topics in ``fused.mcap`` and the joint first in
``report.html``. ``no_mag``: every sensor fused without its magnetometer, the hinge keeping the
segments' headings together.

Outputs of an earlier run are replaced only with ``overwrite``; one run at a time writes into the
folder (:func:`omotion._io.folder_lock`).
"""

from __future__ import annotations

import html as _html
import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import __version__
from .config import file_sha256
from .errors import CalibrationError, OmotionError, OutputExistsError

__all__ = [
    "MultiRunResult",
    "MultiReport",
    "run_multi_session",
    "combine_sensor_pages",
    "build_multi_report",
    "report_multi_session",
    "write_multi_report",
    "report_pdf_paths",
    "joint_pdf_name",
]

MANIFEST = "run.json"


@dataclass(frozen=True)
class MultiRunResult:
    """What :func:`run_multi_session` wrote: the folder, the session, its sensors, the report, the
    calibration verdict per sensor (``none`` when it could not be calibrated) and the notes.
    """

    out_dir: str
    session: str
    sensors: tuple[str, ...]
    report_html: str
    verdicts: dict[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    alignment: dict[str, Any] = field(default_factory=dict)
    joint: dict[str, Any] = field(default_factory=dict)


def planned_outputs(sensors: tuple[str, ...], pdf: bool, joint: Any = None) -> list[str]:
    """The files a run of these sensors writes (``run.json`` aside); ``joint`` a JointRequest."""
    out = ["session.mcap", *(f"calibration.{n}.json" for n in sensors), "fused.mcap", "report.html"]
    if joint is not None:
        out += [joint.json_name, joint.csv_name]
    if pdf:
        out += [f"report.{n}.pdf" for n in sensors]
        if joint is not None:
            out.append(joint_pdf_name(joint.joint))
    return out


def joint_pdf_name(joint: str) -> str:
    """The joint's PDF beside the per-sensor ones: ``report.joint-<name>.pdf`` (a sensor name is an
    identifier, so no ``report.<sensor>.pdf`` can take it).
    """
    return f"report.joint-{joint}.pdf"


def joint_notes(jres: Any, lang: str = "en") -> tuple[str, ...]:
    """The report's notes on a joint: why its heading came from the hinge when that was automatic."""
    reason = getattr(jres, "no_mag_reason", "")
    if not reason:
        return ()
    from .reports.i18n import messages

    return (messages(lang)["joint_auto_no_mag"].format(reason=reason),)


@dataclass(frozen=True)
class MultiReport:
    """A multi-sensor report: the page (``html``), each sensor's one-sensor :class:`Report`, the
    calibration verdict per sensor (``none`` without one), the sensors' notes and the joints shown.
    """

    html: str
    reports: dict[str, Any]
    verdicts: dict[str, str]
    notes: tuple[str, ...]
    joints: tuple[Any, ...] = ()


def build_multi_report(
    session: str,
    recordings: Mapping[str, Any],
    orientations: Mapping[str, Mapping[str, Any]],
    calibrations: Mapping[str, Any],
    *,
    alignment_lines: list[str],
    provenance: Mapping[str, Any] | None = None,
    calibration_errors: Mapping[str, str] | None = None,
    main_filter: str | None = None,
    joints: Any = (),
    lang: str = "en",
) -> MultiReport:
    """The multi-sensor report: every joint's section first (:mod:`omotion.reports.joint`), the clock
    alignment, then one section per sensor, each the body of that sensor's one-sensor report
    (:func:`omotion.reports.html.build_report`).

    Parameters
    ----------
    recordings, orientations, calibrations
        Sensor → Recording; sensor → {filter → Orientation}; sensor → Calibration or None.
    alignment_lines
        :meth:`omotion.ingest.align.ClockAlignment.lines`.
    joints
        :class:`omotion.jointrun.JointResult` of each joint.
    """
    from .reports.html import build_report, render_html
    from .reports.joint import joint_section_html

    errors = dict(calibration_errors or {})
    pages: dict[str, str] = {}
    reports: dict[str, Any] = {}
    verdicts: dict[str, str] = {}
    notes: list[str] = []
    for n, rec in recordings.items():
        report = build_report(
            rec,
            orientations[n],
            calibrations.get(n),
            provenance={**dict(provenance or {}), "sensor": n},
            calibration_error=errors.get(n, ""),
            main_filter=main_filter,
            lang=lang,
        )
        reports[n] = report
        pages[n] = render_html(report)
        a = report.analysis
        verdicts[n] = a.calibration.verdict if a.calibration is not None else "none"
        notes += [f"sensor {n}: {x}" for x in a.notes]
    lead = "".join(joint_section_html(j, verdicts, lang=lang, notes=joint_notes(j, lang)) for j in joints)
    html = combine_sensor_pages(session, pages, alignment_lines, lead)
    return MultiReport(html, reports, verdicts, tuple(notes), tuple(joints))


def report_pdf_paths(pdf: Path, sensors: tuple[str, ...], joints: tuple[str, ...]) -> dict[str, Path]:
    """Where ``omotion report MULTI.mcap --pdf PDF`` writes: the (first) joint's section in ``PDF``
    itself, a further joint in ``<stem>.joint-<name>.pdf``, each sensor's report in ``<stem>.<sensor>.pdf``
    (keys: ``joint:<name>`` and the sensor names).
    """
    out: dict[str, Path] = {}
    for i, j in enumerate(joints):
        out[f"joint:{j}"] = pdf if i == 0 else pdf.with_name(f"{pdf.stem}.joint-{j}{pdf.suffix}")
    for n in sensors:
        out[n] = pdf.with_name(f"{pdf.stem}.{n}{pdf.suffix}")
    return out


def write_multi_report(
    fused: str | os.PathLike[str],
    output: str | os.PathLike[str],
    pdf: str | os.PathLike[str] | None = None,
    *,
    main_filter: str | None = None,
    lang: str = "en",
    paper: str = "a4",
    overwrite: bool = False,
) -> list[Path]:
    """``omotion report`` of a multi-sensor fused file: ``output`` (the HTML page: joints first, then
    per sensor) and, with ``pdf``, the PDFs of :func:`report_pdf_paths`; every output is checked before
    any work. Returns the paths written.
    """
    from .mcap import read_multi_session
    from .reports.html import check_output, write_text_atomic
    from .reports.joint import write_joint_pdf
    from .reports.pdf import write_pdf

    ms = read_multi_session(fused)
    pdfs = report_pdf_paths(Path(pdf), ms.names, tuple(ms.joints)) if pdf is not None else {}
    for p in (Path(output), *pdfs.values()):
        check_output(p, overwrite)
    mrep = report_multi_session(ms, main_filter=main_filter, lang=lang)
    written = [write_text_atomic(output, mrep.html, overwrite=overwrite)]
    for j in mrep.joints:
        key = f"joint:{j.request.joint}"
        if key in pdfs:
            written.append(
                write_joint_pdf(
                    j,
                    pdfs[key],
                    overwrite=overwrite,
                    sensor_verdicts=mrep.verdicts,
                    session=ms.session,
                    lang=lang,
                    paper=paper,
                    notes=joint_notes(j, lang),
                )  # fmt: skip
            )
    for n, rep in mrep.reports.items():
        if n in pdfs:
            write_pdf(rep, pdfs[n], overwrite=overwrite, paper=paper)
            written.append(pdfs[n])
    return written


def report_multi_session(ms: Any, *, main_filter: str | None = None, lang: str = "en") -> MultiReport:
    """:func:`build_multi_report` of a multi-sensor fused file (:class:`omotion.mcap.MultiSession`):
    every sensor's orientations and calibration, the clock alignment and the joints it holds.

    Raises
    ------
    McapFormatError
        A session file (no orientations: run ``omotion fuse``).
    ReportError
        ``main_filter`` not in every sensor's orientations.
    """
    from .errors import ReportError
    from .jointrun import result_from_track

    recs = {n: ms.recording(n) for n in ms.names}
    oris: dict[str, dict[str, Any]] = {}
    for n in ms.names:
        ms.orientation(n)  # a session file is refused here, with the reason
        o = dict(ms.sensors[n].orientations)
        if main_filter is not None:
            if main_filter not in o:
                raise ReportError(
                    "filter not in the file",
                    where=f"sensor {n}",
                    expected=" | ".join(o),
                    found=repr(main_filter),
                )
            o = {main_filter: o[main_filter], **{k: v for k, v in o.items() if k != main_filter}}
        oris[n] = o
    t0 = min(int(r.time_ns[0]) for r in recs.values())
    joints = [result_from_track(j, t0) for j in ms.joints.values()]
    clock = ms.clock
    return build_multi_report(
        ms.session,
        recs,
        oris,
        {n: ms.calibration(n) for n in ms.names},
        alignment_lines=clock.lines() if clock is not None else [],
        provenance=dict(ms.provenance or {}),
        main_filter=main_filter,
        joints=joints,
        lang=lang,
    )


def combine_sensor_pages(
    session: str, pages: Mapping[str, str], alignment_lines: list[str], lead: str = ""
) -> str:
    """One HTML page of the one-sensor report pages ``pages`` (sensor → HTML): the first page's head,
    the session's name and clock alignment, then one ``<section class="sensor" id="sensor-<name>">``
    per sensor holding that page's body. ``lead``: HTML placed first after the header (the joint).
    """
    first = next(iter(pages.values()))
    head = re.search(r"(?s)^(.*?<body[^>]*>)", first)
    if head is None:
        raise OmotionError("report page has no <body>", where="report.html")
    top = re.sub(r"(?s)<title>.*?</title>", f"<title>omotion: {_html.escape(session)}</title>", head.group(1))
    parts = [
        top,
        '<header class="top"><div class="title">',
        f"<h1>{_html.escape(session)}</h1>",
        f'<div class="sub">{len(pages)} sensors: '
        + ", ".join(f'<a href="#sensor-{n}">{_html.escape(n)}</a>' for n in pages)
        + "</div></div></header>",
        lead,
        '<section id="clock-alignment"><h2>Clock alignment</h2><ul>',
        *(f"<li>{_html.escape(line)}</li>" for line in alignment_lines),
        "</ul></section>",
    ]
    for name, page in pages.items():
        body = re.search(r"(?s)<body[^>]*>(.*)</body>", page)
        if body is None:
            raise OmotionError("report page has no <body>", where=f"report of sensor {name}")
        parts += [
            f'<section class="sensor" id="sensor-{name}">',
            f'<h1 class="sensor-name">Sensor {_html.escape(name)}</h1>',
            body.group(1),
            "</section>",
        ]
    parts.append("</body>\n</html>\n")
    return "\n".join(parts)


def run_multi_session(
    paths: Mapping[str, str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    options: Any = None,
    session: str | None = None,
    align: str = "gyro",
    align_params: Any = None,
    joint: str | None = None,
    no_mag: bool = False,
) -> MultiRunResult:
    """Run ingest → calibrate → fuse → report on the sensors of one session (see the module docstring).

    Parameters
    ----------
    paths
        Sensor name → its recording (any format ``omotion ingest`` reads), in session order.
    out_dir
        Output folder (created).
    options
        :class:`omotion.batch.RunOptions` (filters, method, profile, pdf, overwrite, wait, command);
        ``sweep`` is refused (a sweep belongs to one device).
    session, align, align_params
        As for :func:`omotion.ingest.open_sensors` / :func:`omotion.ingest.session_name`.
    joint, no_mag
        ``knee[:left|right]`` / ``elbow[...]``: the joint's angles (module docstring); fuse without
        the magnetometers.

    Raises
    ------
    OmotionError
        Any stage's error (the alignment's refusals included); an existing output without ``overwrite``.
    """
    from ._io import folder_lock, refuse_input_overwrite
    from .batch import RunOptions

    opts = options or RunOptions()
    if opts.sweep:
        raise OmotionError(
            "a magnetometer sweep belongs to one device: a multi-sensor run calibrates each sensor from "
            "its own session (or its device's stored calibration)",
            where="--sweep",
            expected="no --sweep with --sensor",
            found=str(opts.sweep),
        )
    out = Path(out_dir)
    names = tuple(paths)
    req = None
    if joint is not None:
        from .jointrun import parse_joint, require_sensors

        req = parse_joint(joint)
        require_sensors(req, names)
    planned = planned_outputs(names, opts.pdf, req)
    refuse_input_overwrite([Path(p) for p in paths.values()], [out / a for a in (*planned, MANIFEST)])
    if not opts.overwrite:
        existing = [a for a in (*planned, MANIFEST) if (out / a).exists()]
        if existing:
            raise OutputExistsError(
                "outputs exist",
                where=f"{out.name}/{existing[0]}",
                expected="an empty output folder or --overwrite",
                found=", ".join(existing),
            )
    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out, command=opts.command or "omotion run --sensor ...", wait=opts.wait):
        return _pipeline(paths, out, opts, session, align, align_params, planned, req, no_mag)


def _pipeline(
    paths: Mapping[str, str | os.PathLike[str]],
    out: Path,
    opts: Any,
    session: str | None,
    align: str,
    align_params: Any,
    planned: list[str],
    req: Any = None,
    no_mag: bool = False,
) -> MultiRunResult:
    from .calibration.store import calibrate_with_store
    from .calibration.validate import limits_for, validate_calibration
    from .config import config_hashes
    from .fusion import fuse
    from .ingest import open_sensors, session_name
    from .mcap import provenance as mcap_provenance
    from .mcap import write_multi_session
    from .reports.html import write_text_atomic
    from .reports.pdf import write_pdf

    inputs = {n: Path(p) for n, p in paths.items()}
    recs, alignment = open_sensors(inputs, profile=opts.profile, align=align, align_params=align_params)
    name = session_name(recs, session)
    joint_cal = None
    if req is not None:  # refused here, before any output is written
        from .jointrun import calibrate_session_joint

        joint_cal = calibrate_session_joint(req, recs)
    filters = opts.resolved_filters()
    prov = {
        "omotion_version": __version__,
        "command": opts.command or "omotion run --sensor ...",
        "pipeline": "ingest > align clocks > calibrate > fuse > report (per sensor)"
        + (f" > {req.joint} angles" if req is not None else ""),
        **({"joint": f"{req.joint}:{req.side}", "no_mag": no_mag} if req is not None else {}),
        "filters": ",".join(filters),
        "config_sha256": config_hashes(),
        "source_sha256": {n: file_sha256(p) for n, p in inputs.items() if p.is_file()},
    }
    ow = opts.overwrite
    write_multi_session(
        recs,
        out / "session.mcap",
        session=name,
        alignment=alignment.to_dict(),
        provenance=mcap_provenance(prov),
        overwrite=ow,
    )
    notes: list[str] = []
    cals: dict[str, Any] = {}
    cal_errors: dict[str, str] = {}
    for n, rec in recs.items():
        cal = None
        try:
            cal = calibrate_with_store(rec, method=opts.method)[0]
            cal = validate_calibration(cal, limits=limits_for(rec))
        except CalibrationError as exc:
            cal_errors[n] = f"calibration failed: {exc}"
            notes.append(f"sensor {n}: {cal_errors[n]} (orientation uses the magnetometer as recorded)")
        cals[n] = cal
        text = (
            cal.to_json()
            if cal is not None
            else json.dumps({"schema_version": 1, "sensor": n, "error": cal_errors[n]})
        )
        write_text_atomic(out / f"calibration.{n}.json", text, overwrite=ow)
    from .jointrun import fuse_for_joint

    def fuse_sensor(n: str, rec: Any) -> dict[str, Any]:
        res: dict[str, Any] = {}
        for i, f in enumerate(filters):
            try:
                res[f] = fuse(rec, cals[n], filter=f)
            except OmotionError as exc:
                if i == 0:
                    raise
                notes.append(f"sensor {n}: reference filter {f} not run: {exc}")
        return res

    # automatic --no-mag: a joint sensor's magnetometer not calibrated (known now) or disturbed (known
    # from its fusion): the joint's sensors are fused 6-D and the hinge gives the relative heading
    jf = fuse_for_joint(req, recs, fuse_sensor, no_mag=no_mag, cal_errors=cal_errors)
    orientations, auto = jf.orientations, jf.no_mag_reason
    if auto:
        notes.append(f"{req.joint}: heading from the hinge (automatic --no-mag): {auto}")
    jres = None
    tracks = []
    if req is not None:
        from .jointrun import compute_joint, joint_track, write_joint_files

        main = {n: o[filters[0]] for n, o in orientations.items()}
        jres = compute_joint(req, joint_cal, main, no_mag=no_mag, no_mag_reason=auto)
        write_joint_files(jres, out, overwrite=ow)
        tracks = [joint_track(jres)]
    write_multi_session(
        jf.recordings,
        out / "fused.mcap",
        session=name,
        alignment=alignment.to_dict(),
        calibrations=cals,
        orientations={n: list(o.values()) for n, o in orientations.items()},
        provenance=mcap_provenance(prov),
        overwrite=ow,
        joints=tracks,
    )
    mrep = build_multi_report(
        name,
        recs,
        orientations,
        cals,
        alignment_lines=alignment.lines(),
        provenance=prov,
        calibration_errors=cal_errors,
        main_filter=filters[0],
        joints=[jres] if jres is not None else [],
    )
    verdicts = mrep.verdicts
    notes += list(mrep.notes)
    if opts.pdf:
        for n, report in mrep.reports.items():
            write_pdf(report, out / f"report.{n}.pdf", engine=opts.pdf_engine, overwrite=True)
        if jres is not None:
            from .reports.joint import write_joint_pdf

            write_joint_pdf(
                jres, out / joint_pdf_name(jres.request.joint), overwrite=True, sensor_verdicts=verdicts,
                session=name, notes=joint_notes(jres),
            )  # fmt: skip
    report_path = write_text_atomic(out / "report.html", mrep.html, overwrite=ow)
    manifest = {
        "status": "ok",
        "session": name,
        "sensors": {n: p.name for n, p in inputs.items()},
        "input_sha256": prov["source_sha256"],
        "alignment": alignment.to_dict(),
        "verdicts": verdicts,
        "notes": notes,
        **({"joint": _joint_summary(jres)} if jres is not None else {}),
        "omotion_version": __version__,
        "command": prov["command"],
        "outputs": {a: file_sha256(out / a) for a in planned if (out / a).is_file()},
    }
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True), overwrite=True)
    return MultiRunResult(
        out_dir=str(out),
        session=name,
        sensors=tuple(recs),
        report_html=str(report_path),
        verdicts=verdicts,
        notes=tuple(notes),
        alignment=alignment.to_dict(),
        joint=_joint_summary(jres) if jres is not None else {},
    )


def _joint_summary(jres: Any) -> dict[str, Any]:
    """The joint's verdict, reasons and flexion range for run.json and the CLI."""
    import numpy as np

    fl = jres.angles.angles_deg[:, 0]
    cal = jres.calibration
    return {
        "joint": jres.request.joint,
        "side": jres.request.side,
        "no_mag": bool(jres.angles.no_mag),
        "no_mag_reason": jres.no_mag_reason,
        "verdict": cal.gate.verdict,
        "reasons": list(cal.gate.reasons),
        "flexion_min_deg": float(np.nanmin(fl)),
        "flexion_max_deg": float(np.nanmax(fl)),
        "csv": jres.request.csv_name,
        "calibration": jres.request.json_name,
    }
