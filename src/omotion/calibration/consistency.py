"""Field consistency with the gyroscope: whether the calibrated field is a fixed earth vector seen by a
rotating sensor.

A uniform field ``b`` seen by a sensor of orientation ``R(t)`` (sensor → earth) measures
``M(t) = R(t)ᵀ b``: the field direction in the sensor frame turns exactly as the gyroscope says, and its
norm and its dip (the angle to gravity) stay constant. The gyroscope alone gives ``R`` up to a constant
rotation (its integral from an arbitrary start), so ``w(t) = R(t) M(t)`` must stay constant over any
short span. Two things break that:

* **a wrong calibration**: an offset error ``c`` adds ``R(t) c`` to ``w`` — a vector that turns with the
  sensor; a soft-iron error does the same with ``R(t) E M(t)``. A fit that moved the offset the wrong
  way (a sphere fitted to a short session's partial coverage) shows up here, where its own field-norm
  residual cannot show it;
* **a field that is not uniform**: a magnet near a place the sensor passes adds a field that depends on
  the sensor's position, so ``w`` changes while the sensor moves through it — with a plausible norm
  that the norm trimming does not see.

:func:`gyro_orientation` integrates the gyroscope (bias removed) once per session;
:func:`direction_residual` is ``|w(t + Δ) − w(t)| / B`` for every sample; :func:`consistency_mask` turns
it (with the dip and norm deviations) into episodes of inconsistent samples; :func:`held_out_score` scores
a calibration on given samples for the adopt-only-if-better decision (:mod:`omotion.calibration.core`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import quat_from_rotvec, quat_mul, quat_normalize, quat_rotate
from ..moving_average import uniform_filter1d
from ..spans import count_runs, in_spans


def gyro_orientation(
    time_ns: np.ndarray, gyr: np.ndarray, bias_rad_s: np.ndarray | None = None
) -> np.ndarray:
    """Orientation (N, 4) wxyz, sensor → an arbitrary fixed frame, integrated from the gyroscope.

    ``q[k] = q[k−1] ⊗ exp(ω[k−1]·dt[k−1])`` from ``q[0] = 1``; ``gyr`` (N, 3) rad/s, sensor frame, minus
    ``bias_rad_s`` (3,). The product of the N increments is a prefix scan (Hillis–Steele: ⌈log₂ N⌉
    vectorised quaternion products, no Python loop over samples); only relative orientations over short
    spans are used, so the drift of the integral does not matter.
    """
    w = np.asarray(gyr, dtype=float)
    if bias_rad_s is not None:
        w = w - np.asarray(bias_rad_s, dtype=float)
    n = len(time_ns)
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    if n < 2:
        return q
    q[1:] = gyro_increments(time_ns, w)
    s = 1
    while s < n:
        q[s:] = quat_mul(q[:-s], q[s:])
        s *= 2
    return quat_normalize(q)


def gyro_increments(time_ns: np.ndarray, gyr: np.ndarray) -> np.ndarray:
    """The (N−1, 4) rotations ``exp(ω[k]·dt[k])`` between consecutive samples (a non-finite rate
    counts as 0): the factors :func:`gyro_orientation` multiplies.
    """
    dt = np.diff(np.asarray(time_ns, dtype=np.int64)) / 1e9
    w = np.asarray(gyr, dtype=float)[:-1]
    return quat_from_rotvec(np.where(np.isfinite(w), w, 0.0) * dt[:, None])


def quat_angle_between(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between unit quaternions ``p`` and ``q`` (N, 4), row by row."""
    d = np.abs(np.einsum("ij,ij->i", p, q))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def world_field(q: np.ndarray, mag_cal: np.ndarray) -> np.ndarray:
    """``R(t) M(t)`` (N, 3) µT: the calibrated field in the gyroscope's integration frame."""
    return quat_rotate(q, mag_cal)


def lag_pairs(t_s: np.ndarray, lag_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)`` with ``t[j]`` the first sample at or after ``t[i] + lag_s``."""
    t = np.asarray(t_s, dtype=float)
    j = np.searchsorted(t, t + lag_s, side="left")
    i = np.flatnonzero(j < len(t))
    return i, j[i]


def direction_residual(w: np.ndarray, t_s: np.ndarray, lag_s: float, field_ut: float) -> np.ndarray:
    """``|w(t + lag) − w(t)| / B`` per sample (N,), NaN where ``t + lag`` is past the end."""
    i, j = lag_pairs(t_s, lag_s)
    r = np.full(len(w), np.nan)
    d = w[j] - w[i]
    r[i] = np.sqrt(np.einsum("ij,ij->i", d, d)) / field_ut
    return r


def _robust_z(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """(x − median) / (1.4826·MAD) over the ``ok`` samples (NaN stays NaN)."""
    v = x[ok & np.isfinite(x)]
    if len(v) < 10:
        return np.zeros_like(x)
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med)))
    return (x - med) / max(mad, 1e-12)


def _binned_z(x: np.ndarray, key: np.ndarray, ok: np.ndarray, bins: int = 8) -> np.ndarray:
    """Robust z of ``x`` within quantile bins of ``key`` (statistics over the ``ok`` samples of each
    bin): a residual whose size grows with the motion (gyroscope scale error, timing, a small remaining
    calibration error all scale with the turn) is compared with samples of the same motion.
    """
    good = ok & np.isfinite(x) & np.isfinite(key)
    z = np.zeros_like(x)
    if good.sum() < 10 * bins:
        return _robust_z(x, ok)
    edges = np.quantile(key[good], np.linspace(0.0, 1.0, bins + 1))
    b = np.clip(np.searchsorted(edges, key, side="right") - 1, 0, bins - 1)
    for k in range(bins):
        sel = b == k
        z[sel] = _robust_z(x[sel], good[sel])
    return np.where(np.isfinite(key), z, _robust_z(x, ok))


@dataclass(frozen=True)
class Consistency:
    """Per-sample consistency of a calibrated field with the gyroscope and gravity.

    ``direction`` (N,) smoothed ``|w(t+Δ) − w(t)| / B``; ``norm`` (N,) ``|M| / B − 1``; ``dip_deg`` (N,)
    the dip angle (NaN away from low linear acceleration); ``score`` (N,) the largest robust z of the
    three (the deviations beyond their session's own noise).
    """

    direction: np.ndarray
    norm: np.ndarray
    dip_deg: np.ndarray
    score: np.ndarray


def consistency(
    t_s: np.ndarray,
    q: np.ndarray,
    mag_cal: np.ndarray,
    acc: np.ndarray,
    field_ut: float,
    *,
    lag_s: float,
    smooth_s: float,
    acc_tol_m_s2: float,
    ok: np.ndarray | None = None,
    gyr: np.ndarray | None = None,
    max_gyr_rad_s: float = 1.0,
) -> Consistency:
    """Per-sample direction, norm and dip consistency of ``mag_cal`` (N, 3) µT with ``q`` (N, 4).

    ``t_s`` (N,) s; ``acc`` (N, 3) m/s²; ``gyr`` (N, 3) rad/s (the dip is taken at ``|ω|`` below
    ``max_gyr_rad_s`` too when given); ``ok`` the samples the robust statistics are taken on (the
    current inliers; all when None). The direction residual is averaged over ``smooth_s`` (a moving
    mean: the per-sample noise is white, a disturbance lasts) and compared with samples that turned
    as much over the lag; the dip with samples of the same rate.
    """
    from ..conventions import STANDARD_GRAVITY
    from .metrics import dip_angles_deg, norm3

    n = len(t_s)
    ok = np.ones(n, dtype=bool) if ok is None else ok
    rate = (n - 1) / max(float(t_s[-1] - t_s[0]), 1e-9) if n > 1 else 1.0
    r = direction_residual(world_field(q, mag_cal), t_s, lag_s, field_ut)
    fin = np.isfinite(r)
    w = max(1, int(round(smooth_s * rate)))
    r_s = np.where(
        fin,
        uniform_filter1d(np.where(fin, r, 0.0), w, mode="nearest")
        / np.maximum(uniform_filter1d(fin.astype(float), w, mode="nearest"), 1e-9),
        np.nan,
    )
    nr = norm3(mag_cal) / field_ut - 1.0
    still = np.abs(norm3(acc) - STANDARD_GRAVITY) < acc_tol_m_s2
    rate_n = norm3(gyr) if gyr is not None else np.zeros(n)
    if gyr is not None:
        still &= rate_n < max_gyr_rad_s
    dip = np.where(still, dip_angles_deg(mag_cal, acc), np.nan)
    i, j = lag_pairs(t_s, lag_s)
    turn = np.full(n, np.nan)
    turn[i] = quat_angle_between(q[i], q[j])
    turn_s = np.where(np.isfinite(turn), uniform_filter1d(np.nan_to_num(turn), w, mode="nearest"), np.nan)
    z_dir = _binned_z(r_s, turn_s, ok)
    z_norm = np.abs(_robust_z(nr, ok))
    z_dip = np.abs(_binned_z(dip, rate_n, ok & still))
    score = np.fmax(np.fmax(np.nan_to_num(z_dir, nan=0.0), z_norm), np.nan_to_num(z_dip, nan=0.0))
    return Consistency(direction=r_s, norm=nr, dip_deg=dip, score=score)


@dataclass(frozen=True)
class HeldOutScore:
    """A calibration's consistency on held-out samples (lower is better).

    ``direction_ms`` mean of ``(|w(t+Δ) − w(t)| / B)²``; ``norm_std`` std of ``|M| / B``; ``dip_std_deg``
    std of the dip at low linear acceleration (NaN with too few); ``blocks`` per-block
    ``direction_ms`` (for a paired comparison between two calibrations on the same blocks).
    """

    direction_ms: float
    norm_std: float
    dip_std_deg: float
    blocks: np.ndarray
    pairs: int


def held_out_score(
    t_s: np.ndarray,
    q: np.ndarray,
    mag_cal: np.ndarray,
    acc: np.ndarray,
    field_ut: float,
    use: np.ndarray,
    block: np.ndarray,
    n_blocks: int,
    *,
    lag_s: float,
    acc_tol_m_s2: float,
) -> HeldOutScore:
    """Score ``mag_cal`` on the samples ``use`` (N,) bool; ``block`` (N,) int block number of each
    sample. Direction pairs count when both ends are in ``use`` and in the same block.
    """
    from ..conventions import STANDARD_GRAVITY
    from .metrics import dip_angles_deg, norm3

    i, j = lag_pairs(t_s, lag_s)
    keep = use[i] & use[j] & (block[i] == block[j])
    i, j = i[keep], j[keep]
    w = world_field(q, mag_cal)
    d = w[j] - w[i]
    e2 = np.einsum("ij,ij->i", d, d) / field_ut**2
    sums = np.bincount(block[i], weights=e2, minlength=n_blocks)
    counts = np.bincount(block[i], minlength=n_blocks)
    blocks = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    nr = norm3(mag_cal[use]) / field_ut
    a = acc[use]
    still = np.abs(norm3(a) - STANDARD_GRAVITY) < acc_tol_m_s2
    dip_std = (
        float(np.std(dip_angles_deg(mag_cal[use][still], a[still]))) if still.sum() >= 10 else float("nan")
    )
    return HeldOutScore(
        direction_ms=float(e2.mean()) if len(e2) else float("nan"),
        norm_std=float(nr.std()),
        dip_std_deg=dip_std,
        blocks=blocks,
        pairs=int(len(e2)),
    )


# --------------------------------------------------------------------------------------------------
# The consistent fit and the adopt-only-if-better decision
# --------------------------------------------------------------------------------------------------


def fit_consistent(recording, method: str, *, params, gate, consistency_params, gyro_bias_rad_s):
    """The magnetometer fit on the samples consistent with the gyroscope.

    Fit (norm trimming only) → per-sample direction, norm and dip consistency under that fit → the
    inconsistent samples (beyond ``mad_k`` robust standard deviations, with their run beyond
    ``mad_k_low``, as time episodes) are excluded → refit, until the exclusion no longer changes
    (at most ``max_iter`` rounds).

    Returns
    -------
    (MagCalibration, exclude, info)
        The fit; ``exclude`` (N,) bool over the recording's rows, the inconsistent samples (None when
        the check is disabled); ``info`` the counts reported in the record (``inconsistent_samples``,
        ``inconsistent_episodes``, ``consistency_rounds``).
    """
    from .magnetometer import _close_in_time, _hysteresis, fit_magnetometer, mag_samples

    pm, pc = params, consistency_params
    cal = fit_magnetometer(recording, method, params=pm, gate=gate)
    if not pc.enabled:
        return cal, None, {}
    s = mag_samples(recording, pm)
    q = gyro_orientation(recording.time_ns, recording.gyr, gyro_bias_rad_s)[s.index]
    n_rows = len(recording)
    bad = np.zeros(len(s.mag), dtype=bool)
    rounds = 0
    for _ in range(pc.max_iter):
        rounds += 1
        ok = ~in_spans(s.t_s, cal.excluded_spans_s)
        c = consistency(
            s.t_s,
            q,
            cal.apply(s.mag),
            s.acc,
            cal.field_ut,
            lag_s=pc.lag_s,
            smooth_s=pc.smooth_s,
            acc_tol_m_s2=pm.dip_acc_tol_m_s2,
            ok=ok,
            gyr=s.gyr,
            max_gyr_rad_s=pm.dip_max_gyr_rad_s,
        )
        new = _close_in_time(
            _hysteresis(c.score > pc.mad_k, c.score > pc.mad_k_low),
            s.t_s,
            pm.exclusion_gap_fill_s,
            pm.exclusion_margin_s,
        )
        # stable: no sample changed, or (after the first exclusion) fewer than 0.5 % did — a refit on
        # 99.5 % of the same samples does not move the fit (on BROAD it saved 1-2 of 4 fits)
        changed = int(np.count_nonzero(new != bad))
        if changed == 0 or (rounds > 1 and changed < 0.005 * len(bad)):
            break
        bad = new
        rows = np.zeros(n_rows, dtype=bool)
        rows[s.index] = bad
        cal = fit_magnetometer(recording, method, params=pm, gate=gate, exclude=rows)
    rows = np.zeros(n_rows, dtype=bool)
    rows[s.index] = bad
    info = {
        "inconsistent_samples": int(bad.sum()),
        "inconsistent_episodes": count_runs(bad),
        "consistency_rounds": rounds,
    }
    cal = _with_metrics(cal, info)
    return cal, rows, info


def _with_metrics(cal, extra):
    import dataclasses

    return dataclasses.replace(cal, metrics=dataclasses.replace(cal.metrics, **extra))


@dataclass(frozen=True)
class Decision:
    """The adopt-only-if-better comparison of a fitted candidate with the incumbent (identity or a
    stored calibration) on held-out blocks.

    ``adopt``: the candidate won; ``reason``: one sentence with the numbers; ``numbers``: the scores
    (JSON-able floats) written to the record.
    """

    adopt: bool
    reason: str
    numbers: dict


def held_out_decision(
    recording,
    candidate,
    incumbent,
    incumbent_name: str,
    *,
    params,
    gate,
    consistency_params,
    gyro_bias_rad_s,
    exclude=None,
    rest_mask=None,
) -> Decision:
    """Fit the candidate's method on alternate time blocks (folds A and B), score each fold's fit on the
    other fold's blocks, score the incumbent on the same samples, and decide (see
    :class:`~omotion.calibration.params.ConsistencyParams` for the rule).
    """
    import dataclasses

    from ..errors import CalibrationError
    from .magnetometer import fit_magnetometer, mag_samples

    pm, pc = params, consistency_params
    s = mag_samples(recording, pm)
    t = s.t_s
    dur = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    block_s = min(pc.block_s, dur / 8.0) if dur > 0 else pc.block_s
    blk = ((t - t[0]) // block_s).astype(np.intp)
    nb = int(blk.max()) + 1
    fold = blk % 2
    q = gyro_orientation(recording.time_ns, recording.gyr, gyro_bias_rad_s)[s.index]
    use = np.ones(len(t), dtype=bool)
    if exclude is not None:
        use &= ~np.asarray(exclude, dtype=bool)[s.index]
    if rest_mask is not None:
        use &= ~np.asarray(rest_mask, dtype=bool)[s.index]  # at rest both models see noise only
    kw = dict(lag_s=pc.lag_s, acc_tol_m_s2=pm.dip_acc_tol_m_s2)
    inc = held_out_score(t, q, incumbent.apply(s.mag), s.acc, incumbent.field_ut, use, blk, nb, **kw)
    cand_blocks = np.full(nb, np.nan)
    cand_norm: list[float] = []
    inc_norm: list[float] = []
    offsets = []
    method = candidate.method if candidate.method in ("sphere", "ellipsoid", "minmax") else "auto"
    pm_fold = dataclasses.replace(pm, max_excluded_pct=max(pm.max_excluded_pct, 90.0))
    for f in (0, 1):
        m = np.asarray(recording.mag, dtype=float).copy()
        rows_f = np.zeros(len(m), dtype=bool)
        rows_f[s.index[fold != f]] = True
        m[rows_f] = np.nan
        try:
            # the full fit already enforced max_excluded_pct; a fold may hold more of the disturbed blocks
            cf = fit_magnetometer(
                dataclasses.replace(recording, mag=m), method, params=pm_fold, gate=gate, exclude=exclude
            )
        except CalibrationError as exc:
            return Decision(
                False,
                f"the candidate could not be validated on held-out blocks (fold fit: "
                f"{exc}); the {incumbent_name} is kept",
                {"held_out_fold_error": str(exc)},
            )
        offsets.append(cf.offset_ut)
        held = use & (fold != f)
        sc = held_out_score(t, q, cf.apply(s.mag), s.acc, cf.field_ut, held, blk, nb, **kw)
        sel = (np.arange(nb) % 2) != f
        cand_blocks[sel] = sc.blocks[sel]
        cand_norm.append(sc.norm_std)
        inc_norm.append(
            held_out_score(
                t, q, incumbent.apply(s.mag), s.acc, incumbent.field_ut, held, blk, nb, **kw
            ).norm_std
        )
    d = inc.blocks - cand_blocks
    ok = np.isfinite(d)
    nums: dict = {"held_out_blocks": int(ok.sum()), "held_out_block_s": float(block_s)}
    if ok.sum() < 4:
        return Decision(
            False,
            f"too few held-out blocks with motion ({int(ok.sum())}, 4 needed) to judge the "
            f"candidate; the {incumbent_name} is kept",
            nums,
        )
    d = d[ok]
    se = float(d.std(ddof=1) / np.sqrt(len(d)))
    z = float(d.mean() / se) if se > 0 else (np.inf if d.mean() > 0 else 0.0)
    a_inc = float(np.degrees(np.sqrt(np.mean(inc.blocks[ok]))))
    a_cand = float(np.degrees(np.sqrt(np.mean(cand_blocks[ok]))))
    gain = a_inc - a_cand
    n_inc, n_cand = float(np.mean(inc_norm)) * 100.0, float(np.mean(cand_norm)) * 100.0
    nums.update(
        direction_rms_deg_incumbent=a_inc,
        direction_rms_deg_candidate=a_cand,
        direction_gain_deg=gain,
        direction_gain_z=z if np.isfinite(z) else 1e9,
        norm_std_pct_incumbent=n_inc,
        norm_std_pct_candidate=n_cand,
        fold_offset_difference_ut=float(np.linalg.norm(offsets[0] - offsets[1])),
    )
    text = (
        f"held-out direction consistency {a_cand:.2f}° (candidate) vs {a_inc:.2f}° ({incumbent_name}), "
        f"gain {gain:+.2f}° (z {z:+.1f}); held-out norm std {n_cand:.2f} % vs {n_inc:.2f} %"
    )
    if not z >= pc.adopt_min_z:
        return Decision(
            False,
            f"not adopted: the fitted calibration is not significantly more consistent than "
            f"the {incumbent_name} ({text}; needs z >= {pc.adopt_min_z:g})",
            nums,
        )
    if gain < pc.adopt_min_gain_deg:
        return Decision(
            False,
            f"not adopted: the fitted calibration gains too little over the {incumbent_name} "
            f"({text}; needs a gain >= {pc.adopt_min_gain_deg:g}°)",
            nums,
        )
    if n_cand > n_inc * (1.0 + pc.adopt_norm_tolerance_pct / 100.0):
        return Decision(
            False,
            f"not adopted: the fitted calibration makes the field norm less constant than the "
            f"{incumbent_name} on held-out blocks ({text})",
            nums,
        )
    return Decision(
        True, f"adopted: more consistent than the {incumbent_name} on held-out blocks ({text})", nums
    )
