"""The calibration quality gate: pass / warn / fail, with reasons that say what to do."""

from __future__ import annotations

from ..records import VERDICTS, GateResult, MagCalibration
from .metrics import AccCheck, GyroCheck
from .params import GateThresholds

_LEVELS = VERDICTS


def evaluate_gate(
    mag: MagCalibration,
    thresholds: GateThresholds | None = None,
    *,
    acc_check: AccCheck | None = None,
    gyro_check: GyroCheck | None = None,
) -> GateResult:
    """Judge a calibration against its thresholds.

    The verdict is the worst of: residual RMS of ``|M| − B`` (pass < ``residual_ut``, warn <
    ``residual_ut_warn``, else fail); field-norm std in % of B (pass ≤ ``norm_std_pct_pass``, warn ≤
    ``norm_std_pct_warn``, else fail); sphere coverage (pass ≥ ``coverage_pct_pass``, warn ≥
    ``coverage_pct_warn``, else fail); dip-angle std (warn above ``dip_std_deg_warn``); the
    accelerometer check (warn when flagged) and the gyroscope bias (warn when no rest segment was
    found). Each reason starts with its level and says what to do.

    Parameters
    ----------
    mag
        The fitted magnetometer calibration (its ``metrics``).
    thresholds
        Defaults when None.
    acc_check, gyro_check
        The checks :func:`omotion.calibration.calibrate` makes (optional).
    """
    th = thresholds or GateThresholds()
    level = 0
    reasons: list[str] = []

    def add(lv: int, text: str) -> None:
        nonlocal level
        level = max(level, lv)
        reasons.append(f"{_LEVELS[lv]}: {text}")

    m = mag.metrics
    redo = "repeat the sweep away from metal (steel furniture, magnets, electronics)"
    richer = "" if mag.method == "ellipsoid" else ", or try --method ellipsoid"
    r = m.residual_ut
    if r is not None and r >= th.residual_ut:
        lv = 1 if r < th.residual_ut_warn else 2
        add(
            lv,
            f"residual {r:.2f} µT (pass < {th.residual_ut:g} µT, warn < {th.residual_ut_warn:g} µT): "
            f"{redo}{richer}",
        )
    ns = m.norm_std_pct
    if ns is not None and ns > th.norm_std_pct_pass:
        lv = 1 if ns <= th.norm_std_pct_warn else 2
        add(
            lv,
            f"field-norm std {ns:.1f} % of B (pass <= {th.norm_std_pct_pass:g} %, warn <= "
            f"{th.norm_std_pct_warn:g} %): {redo}{richer}",
        )
    cov = m.coverage_pct
    if cov is not None and cov < th.coverage_pct_pass:
        lv = 1 if cov >= th.coverage_pct_warn else 2
        add(
            lv,
            f"coverage {cov:.0f} % (pass >= {th.coverage_pct_pass:g} %): rotate the sensor through more "
            "orientations, or pass --sweep",
        )
    dip = m.dip_std_deg
    if dip is not None and dip > th.dip_std_deg_warn:
        add(
            1,
            f"dip-angle std {dip:.1f}° (warn above {th.dip_std_deg_warn:g}°): the field direction moves "
            f"relative to gravity (a disturbance or a soft-iron error); {redo}",
        )
    s_mean = m.session_norm_mean_ut
    if s_mean is not None:
        dev = 100.0 * (s_mean - mag.field_ut) / mag.field_ut
        if abs(dev) > th.session_field_dev_pct_warn:
            add(
                1,
                f"the session's field strength under the sweep's calibration is {dev:+.1f} % from the "
                f"sweep's B (warn beyond {th.session_field_dev_pct_warn:g} %): make the sweep in the same "
                "place and with the same sensor and mounting as the session",
            )
    s_std = m.session_norm_std_pct
    if s_std is not None and s_std > th.session_norm_std_pct_warn:
        add(
            1,
            f"the session's field-norm std is {s_std:.1f} % of B under the sweep's calibration (warn "
            f"above {th.session_norm_std_pct_warn:g} %): the session has magnetic disturbances; keep "
            "metal and magnets away from the sensor, and treat heading with care",
        )
    if acc_check is not None and acc_check.flagged:
        add(
            1,
            f"accelerometer |a| at rest {acc_check.norm_mean_m_s2:.3f} m/s², "
            f"{acc_check.norm_error_pct:+.1f} % from g (tolerance {th.acc_norm_tol_pct:g} %): "
            "check the accelerometer unit in the device profile, or have the accelerometer recalibrated",
        )
    if gyro_check is not None and not gyro_check.estimated:
        add(
            1,
            f"no rest segment of at least {gyro_check.min_duration_s:g} s: gyroscope bias not "
            "estimated (0 used); keep the sensor still for a few seconds at the start of the session",
        )
    return GateResult(verdict=_LEVELS[level], reasons=tuple(reasons), thresholds=th.to_dict())  # type: ignore[arg-type]
