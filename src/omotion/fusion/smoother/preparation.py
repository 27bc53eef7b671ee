"""Input preparation of the smoother: rest flags, the smoothed acc and its variances, the field
references, the initial state and the packed kernel parameters (:func:`prepare` → :class:`Prepared`).

Vectorised numpy and numba passes, shared by the fast kernels and the slow reference
(:mod:`omotion.fusion.reference_ekf`); the numpy versions of the fused kernels (``*_numpy``) are what
the tests compare them with.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..._spill import _Store, median, median_of_blocks, release_rows, released_behind, row_spans
from ...conventions import DEG, STANDARD_GRAVITY, quat_from_euler, xyzw_to_wxyz
from ...errors import FusionError
from .. import _smoother_kernels as K
from ..base import FusionInputs
from .latency import delay_for
from .params import SmootherParams
from .threads import _parallel


@dataclass(frozen=True)
class Prepared:
    """Everything the kernels need, derived once from the inputs and the parameters.

    ``acc`` (N, 3) the acc measurement (gyro-compensated average when smoothing); ``acc_var`` (N,)
    variance of the acc direction per sample, rad² (inf = not used); ``acc_rejected`` (N,) the
    samples flagged (raw specific force away from g, or not used); ``rest`` (N,)
    bool; ``mag`` (N, 3) µT with NaN rows where absent; ``prm`` the packed kernel parameters;
    ``q0`` (4,), ``b0`` (3,), ``P0`` (6, 6) the initial state; ``gravity_ms2``, ``mag_norm_ut``,
    ``mag_dip_deg`` the references used; ``mag_rejected`` (N,) the samples left out of the heading
    updates as inconsistent with the gyroscope (their ``mag`` rows are NaN; None: rejection off);
    ``sample_delay_s`` the delay the estimate is advanced by, s (:mod:`.latency`); ``rest_bias``
    (3,) rad/s the median gyro at rest, the bias of that advance (set by the passes); ``kept`` the
    :class:`~omotion._spill._Store` that holds ``acc``, ``acc_var`` and ``acc_var_tilt`` (the passes release
    its pages as they go; None once they are done).
    """

    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    dt: np.ndarray
    acc_var: np.ndarray
    rest: np.ndarray
    prm: np.ndarray
    q0: np.ndarray
    b0: np.ndarray
    P0: np.ndarray
    has_mag: bool
    gravity_ms2: float
    mag_norm_ut: float
    mag_dip_deg: float
    acc_rejected: np.ndarray | None = None
    epoch: int = 1
    acc_var_tilt: np.ndarray | None = None
    mag_rejected: np.ndarray | None = None
    sample_delay_s: float = 0.0
    rest_bias: np.ndarray | None = None
    kept: _Store | None = None


def _window_std(x: np.ndarray, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Centred moving mean and per-axis std of (N, 3) over ``w`` samples (edges use what exists)."""
    n = len(x)
    c1 = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)])
    c2 = np.vstack([np.zeros((1, 3)), np.cumsum(x * x, axis=0)])
    half = w // 2
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    cnt = (hi - lo)[:, None].astype(float)
    mean = (c1[hi] - c1[lo]) / cnt
    var = np.maximum((c2[hi] - c2[lo]) / cnt - mean * mean, 0.0)
    return mean, np.sqrt(var)


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving mean of (N,) over ``w`` samples (edges use what exists)."""
    n = len(x)
    c1 = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(n)
    lo = np.clip(idx - w // 2, 0, n)
    hi = np.clip(idx + w // 2 + 1, 0, n)
    return (c1[hi] - c1[lo]) / (hi - lo)


def detect_rest(
    gyr: np.ndarray, acc: np.ndarray, sample_rate_hz: float, params: SmootherParams
) -> np.ndarray:
    """(N,) bool: samples at rest (centred window of ``params.rest_window_s``; numba kernel).

    Not :func:`omotion.calibration.gyro.detect_rest`, on purpose: that one keeps only sure rest runs
    (at least 1 s, edges trimmed) to average a bias over; this one flags every sample for the
    zero-rate update and the acc noise level, short pauses included (see that function's Notes for
    the measured disagreement).
    """
    w = max(3, int(round(params.rest_window_s * sample_rate_hz)))
    out = np.empty(len(gyr), dtype=np.bool_)
    K.rest_kernel(
        np.ascontiguousarray(gyr, dtype=float),
        np.ascontiguousarray(acc, dtype=float),
        w // 2,
        params.rest_gyr_std_rad_s,
        params.rest_gyr_max_rad_s,
        params.rest_acc_std_ms2,
        out,
    )
    return out


def detect_rest_numpy(
    gyr: np.ndarray, acc: np.ndarray, sample_rate_hz: float, params: SmootherParams
) -> np.ndarray:
    """Vectorised numpy version of :func:`detect_rest` (the reference the tests compare with)."""
    w = max(3, int(round(params.rest_window_s * sample_rate_hz)))
    gm, gs = _window_std(gyr - np.median(gyr, axis=0), w)
    _, as_ = _window_std(acc - np.median(acc, axis=0), w)
    gm = gm + np.median(gyr, axis=0)
    return (
        (np.linalg.norm(gs, axis=1) < params.rest_gyr_std_rad_s)
        & (np.linalg.norm(gm, axis=1) < params.rest_gyr_max_rad_s)
        & (np.linalg.norm(as_, axis=1) < params.rest_acc_std_ms2)
    )


def smooth_acc(
    gyr: np.ndarray,
    acc: np.ndarray,
    dt: np.ndarray,
    rest: np.ndarray,
    use: np.ndarray,
    sample_rate_hz: float,
    window_s: float,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Gyro-compensated centred average of the specific force (numba kernel).

    Parameters
    ----------
    gyr : (N, 3) rad/s; acc : (N, 3) m/s²; dt : (N,) s; rest : (N,) bool (its median gyro is the
    bias removed before integrating); use : (N,) bool, the samples that enter the averages;
    window_s : window length, s; out : (N, 3) float64 to write into (a new array when None).

    Returns
    -------
    (N, 3) m/s², sensor frame of each sample; NaN rows where the window holds no usable sample.
    """
    bias = _column_medians(gyr, rest) if rest.sum() >= 10 else np.zeros(3)
    half = max(0, int(round(0.5 * window_s * sample_rate_hz)))
    out = np.empty_like(acc) if out is None else out
    weight = np.empty(0)  # the counts are not used
    K.acc_smooth_kernel(
        np.ascontiguousarray(gyr),
        np.ascontiguousarray(acc),
        np.ascontiguousarray(dt),
        np.ascontiguousarray(bias, dtype=float),
        np.ascontiguousarray(use, dtype=np.bool_),
        half,
        out,
        weight,
    )
    return out


def smooth_acc_numpy(gyr, acc, dt, bias, use, half):
    """Slow reference of the acc smoothing (scipy Rotation, explicit windows), for the tests."""
    from scipy.spatial.transform import Rotation

    n = len(acc)
    steps = Rotation.from_rotvec((gyr - bias) * dt[:, None])
    rots = [Rotation.identity()]
    for k in range(1, n):
        rots.append(rots[-1] * steps[k])
    ag = np.array([r.apply(a) for r, a in zip(rots, acc, strict=True)])
    out = np.full((n, 3), np.nan)
    for k in range(n):
        sl = slice(max(0, k - half), min(n, k + half + 1))
        u = use[sl]
        if u.any():
            out[k] = rots[k].inv().apply(ag[sl][u].mean(axis=0))
    return out


def _triad(acc: np.ndarray, mag: np.ndarray | None) -> np.ndarray:
    """Quaternion wxyz sensor → ENU from one acc (3,) and optionally one mag (3,) sample."""
    from scipy.spatial.transform import Rotation

    up = acc / np.linalg.norm(acc)
    if mag is not None and np.all(np.isfinite(mag)):
        east = np.cross(mag, up)
        if np.linalg.norm(east) > 1e-6 * np.linalg.norm(mag):
            east /= np.linalg.norm(east)
            north = np.cross(up, east)
            rot = np.vstack([east, north, up])  # rows: earth axes in sensor coordinates
            return xyzw_to_wxyz(Rotation.from_matrix(rot).as_quat())
    roll = math.atan2(up[1], up[2])
    pitch = math.atan2(-up[0], math.hypot(up[1], up[2]))
    return quat_from_euler(roll, pitch, 0.0)


def _rows_finite(a: np.ndarray) -> np.ndarray:
    """(N,) bool: rows of (N, 3) with three finite values (column-wise, much faster than
    ``isfinite(a).all(axis=1)`` on long arrays).
    """
    return np.isfinite(a[:, 0]) & np.isfinite(a[:, 1]) & np.isfinite(a[:, 2])


def _norm3(a: np.ndarray) -> np.ndarray:
    """(N,) Euclidean norm of the rows of (N, 3)."""
    return np.sqrt(a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2])


def _check_inputs(inputs: FusionInputs) -> int:
    n = len(inputs.time_ns)
    if n < 2:
        raise FusionError(
            "recording too short for the smoother",
            where="FusionInputs",
            expected="at least 2 samples",
            found=f"{n}",
        )
    for name in ("acc", "gyr") + (("mag",) if inputs.mag is not None else ()):
        a = getattr(inputs, name)
        if a.shape != (n, 3):
            raise FusionError(
                f"wrong shape of {name}", where="FusionInputs", expected=f"({n}, 3)", found=f"{a.shape}"
            )
    for name in ("acc", "gyr"):
        a = getattr(inputs, name)
        if all(np.isfinite(a[lo:hi]).all() for lo, hi in row_spans(n)):  # no whole (N, 3) mask
            continue
        bad = ~_rows_finite(a)
        if bad.any():
            raise FusionError(
                f"non-finite {name} sample",
                where=f"sample {int(np.argmax(bad))}",
                expected="finite values",
                found=f"{int(bad.sum())} bad rows",
            )
    dt = np.asarray(inputs.dt_s, dtype=float)
    if dt.shape != (n,) or not all(
        np.isfinite(dt[lo:hi]).all() and (dt[lo:hi] > 0).all() for lo, hi in row_spans(n)
    ):
        raise FusionError(
            "invalid sample periods dt_s",
            where="FusionInputs",
            expected=f"({n},) positive finite seconds",
            found=f"shape {dt.shape}",
        )
    return n


def _acc_var_numpy(acc, gyr, rest, raw_reject, p: SmootherParams, g: float, fs: float, colour_a: float):
    """Vectorised numpy version of ``K.acc_var_kernel`` (the reference): returns the acc with NaN
    → 0 (N, 3), the direction variance (N,) rad² and the ``acc_rejected`` flags (N,).
    """
    n = len(acc)
    dev = _norm3(acc) - g
    w2 = np.einsum("ij,ij->i", gyr, gyr)
    wl = max(1, int(round(p.acc_level_window_s * fs)))
    lin2 = p.acc_motion_ms2**2 + (p.acc_lever_arm_m * w2) ** 2 + _moving_mean(dev * dev, wl)
    var_motion = (p.acc_noise_ms2**2 + lin2 * colour_a) * (1.0 + (dev / p.acc_dev_scale_ms2) ** 2)
    acc_var = np.where(rest, np.full(n, p.acc_noise_ms2**2), var_motion) / (g * g)
    # without smoothing a rejected sample is not used; with smoothing it is flagged, and its
    # window average is used unless that itself departs from g by more than acc_reject_ms2
    skip = np.abs(dev) > p.acc_reject_ms2
    if p.acc_smooth_window_s <= 0:
        skip |= raw_reject
    acc_var[skip | ~np.isfinite(acc_var)] = np.inf
    return np.where(np.isfinite(acc), acc, 0.0), acc_var, raw_reject | skip


def _mag_ref_numpy(acc, mag):
    """Vectorised numpy version of ``K.mag_ref_kernel``: field norm (N,) µT, dip (N,) degrees
    (meaningful where valid) and validity (N,).
    """
    an = _norm3(acc)
    mn = _norm3(mag)
    valid = np.isfinite(mn) & (mn > 0) & np.isfinite(an) & (an > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        am = acc[:, 0] * mag[:, 0] + acc[:, 1] * mag[:, 1] + acc[:, 2] * mag[:, 2]
        dip = np.degrees(np.arcsin(np.clip(-am / (an * mn), -1.0, 1.0)))
    return mn, dip, valid


def _field_refs(
    inputs: FusionInputs, acc: np.ndarray, mag: np.ndarray, rest: np.ndarray, has_mag: bool
) -> tuple[float, float]:
    """Reference field norm (µT) and dip (degrees): the calibration's if given, else the medians
    over the rest samples (all valid samples if fewer than 10 at rest); NaN without a magnetometer.
    """
    if not has_mag:
        return float("nan"), float("nan")
    if inputs.mag_field_ut is not None and inputs.mag_dip_deg is not None:
        return float(inputs.mag_field_ut), float(inputs.mag_dip_deg)  # both given: no medians to take
    n = len(acc)
    f8 = np.dtype(np.float64)
    # the per-sample norm and dip in a store (spilled on a long recording, its pages dropped as the
    # kernel writes them); each median partitions its one boolean-index copy in place
    # (overwrite_input: the same order statistics, so the same value, without np.median's own copy)
    refs = _Store({"mn": ((n,), f8), "dip": ((n,), f8)})
    mn, dip = refs.arrays["mn"], refs.arrays["dip"]
    valid = np.empty(n, dtype=np.bool_)
    with released_behind(mn, dip, acc, mag):
        K.mag_ref_kernel(acc, mag, mn, dip, valid)  # one pass; numpy version: _mag_ref_numpy
        use = valid & rest if (valid & rest).sum() >= 10 else valid
        del valid
        mag_norm = _median_of(mn, use) if inputs.mag_field_ut is None else float(inputs.mag_field_ut)
        mag_dip = _median_of(dip, use) if inputs.mag_dip_deg is None else float(inputs.mag_dip_deg)
    return mag_norm, mag_dip


def _median_of(x: np.ndarray, use: np.ndarray) -> float:
    """``float(np.median(x[use]))`` without a copy of the selection (:func:`omotion._spill.median`)."""
    return median(x, use)


def _nan_rows(n: int) -> np.ndarray:
    """(N, 3) NaN, the mag of a run without a magnetometer (the kernels read it, never use it): in a
    :class:`~omotion._spill._Store` (in memory, or spilled on a long recording), filled block by
    block, each block's pages out of the process once written (the forward chunks read it back).
    """
    store = _Store({"mag": ((n, 3), np.dtype(np.float64))})
    mag = store.arrays["mag"]
    for lo, hi in row_spans(n):
        mag[lo:hi] = np.nan
        store.release(lo, hi)
    return mag


def _column_medians(a: np.ndarray, use: np.ndarray) -> np.ndarray:
    """``np.median(a[use], axis=0)`` of (N, 3) ``a`` column by column, no copy of the selection
    (:func:`omotion._spill.median_of_blocks`: the same values).
    """
    n = len(a)
    return np.array(
        [
            median_of_blocks(lambda lo, hi, j=j: np.asarray(a[lo:hi, j], np.float64)[use[lo:hi]], n)
            for j in range(3)
        ]
    )


def prepare(inputs: FusionInputs, params: SmootherParams) -> Prepared:
    """Derive the kernel inputs (rest flags, acc variances, references, initial state).

    Each step reads the inputs whole; when they are spilled (``omotion run`` of a long session:
    the calibrated copies of ``omotion.fusion.api.prepare_inputs``, the recording) their pages, and
    those of the prepared acc and its variances, are dropped behind the steps as they go
    (:func:`omotion._spill.released_behind`) and again after each step.
    """
    with contextlib.ExitStack() as releasing:
        releasing.enter_context(released_behind(inputs.acc, inputs.gyr, inputs.mag, inputs.dt_s))
        return _prepare(inputs, params, releasing)


def _prepare(inputs: FusionInputs, params: SmootherParams, releasing: contextlib.ExitStack) -> Prepared:
    n = _check_inputs(inputs)
    fs = float(inputs.sample_rate_hz)
    gyr = np.ascontiguousarray(inputs.gyr, dtype=float)
    acc = np.ascontiguousarray(inputs.acc, dtype=float)
    dt = np.ascontiguousarray(inputs.dt_s, dtype=float)
    mag_in = inputs.mag
    mag_ok = _rows_finite(np.asarray(mag_in, dtype=float)) if mag_in is not None else None
    has_mag = mag_ok is not None and bool(mag_ok.any())
    if has_mag:
        mag = np.asarray(mag_in, dtype=float)
        bad = ~mag_ok
        if bad.any() and not np.isnan(mag[bad]).all():  # a partly bad row: blank it, on a copy
            mag = mag.copy()
            mag[bad] = np.nan
    else:
        mag = _nan_rows(n)

    def done_with_inputs() -> None:
        # the recording's arrays, when they are spilled (omotion.runinput): each step reads them
        # whole; what it read leaves the process's memory before the next (the data stays in the file)
        for a in (gyr, acc, mag_in, dt):
            release_rows(a)

    done_with_inputs()  # what the checks above and the inputs' preparation read
    rest = detect_rest(gyr, acc, fs, params)
    done_with_inputs()
    # |a| block by block, never whole (the same values: _norm3 is row by row): its any, its median
    # at rest (g) and the raw rejection below
    if not any((_norm3(acc[lo:hi]) > 0).any() for lo, hi in row_spans(n)):
        raise FusionError(
            "the accelerometer reads 0 in every sample",
            where="FusionInputs",
            expected="gravity (about 1 g) in the accelerometer: the smoother levels on it",
            found=f"|acc| = 0 in all {n} samples",
        )
    done_with_inputs()
    g = (
        median_of_blocks(lambda lo, hi: _norm3(acc[lo:hi])[rest[lo:hi]], n)
        if rest.sum() >= 10
        else STANDARD_GRAVITY
    )

    p = params
    # the acc measurement and its variances, read by both passes: in memory or, on a long
    # recording, in a memory-mapped file whose pages the passes release as they go (omotion._spill)
    tilt_own = (p.tilt_acc_motion_ms2, p.tilt_acc_lever_arm_m) != (p.acc_motion_ms2, p.acc_lever_arm_m)
    f8 = np.dtype(np.float64)
    kept = _Store({"acc": ((n, 3), f8), "var": ((n,), f8), "var_tilt": ((n if tilt_own else 0,), f8)})
    releasing.enter_context(released_behind(*kept.arrays.values()))  # its pages too, as written
    use_all = np.ones(n, dtype=bool)
    # every sample enters the acc averages: leaving out the large ones would bias the mean of the
    # linear acceleration, which is what averages to zero
    acc_s = kept.arrays["acc"]
    if p.acc_smooth_window_s > 0 and _parallel(n):
        # long recording: the (GIL-free) smoothing kernel runs in a second thread meanwhile
        with ThreadPoolExecutor(max_workers=1) as ex:
            fut = ex.submit(smooth_acc, gyr, acc, dt, rest, use_all, fs, p.acc_smooth_window_s, acc_s)
            mag_norm, mag_dip = _field_refs(inputs, acc, mag, rest, has_mag)
            fut.result()
    else:
        mag_norm, mag_dip = _field_refs(inputs, acc, mag, rest, has_mag)
        if p.acc_smooth_window_s > 0:
            smooth_acc(gyr, acc, dt, rest, use_all, fs, p.acc_smooth_window_s, acc_s)
    del use_all
    kept.release(0, n)
    done_with_inputs()

    # acc direction variance per sample (rad²)
    med_dt = median(dt)  # np.median's value, no whole copy (omotion._spill)
    colour_a = max(1.0, 2.0 * p.acc_motion_corr_s / med_dt)
    raw_reject = np.empty(n, dtype=np.bool_)
    for lo, hi in row_spans(n):
        raw_reject[lo:hi] = np.abs(_norm3(acc[lo:hi]) - g) > p.acc_reject_ms2
    done_with_inputs()
    # one fused numba pass (the numpy version, same arithmetic, is _acc_var_numpy); without the
    # smoothing its acc (NaN -> 0) is written into the kept array, never over the input
    acc_in = acc_s if p.acc_smooth_window_s > 0 else acc
    acc = acc_s
    wl = max(1, int(round(p.acc_level_window_s * fs)))
    # the kernel's running sum (8 B a sample): in a store, spilled on a long recording, its pages
    # dropped behind the kernel as it writes and reads it (the same values: a shared file mapping)
    scratch = _Store({"cs": ((n + 1,), f8)}).arrays["cs"]
    releasing.enter_context(released_behind(scratch))

    def acc_variance(a_in, motion_ms2, lever_m, a_out, rejected, var):
        K.acc_var_kernel(
            a_in,
            gyr,
            rest,
            raw_reject,
            p.acc_smooth_window_s <= 0,
            g,
            wl,
            p.acc_noise_ms2**2,
            motion_ms2**2,
            lever_m,
            colour_a,
            p.acc_dev_scale_ms2,
            p.acc_reject_ms2,
            a_out,
            var,
            rejected,
            scratch,
        )
        kept.release(0, n)
        done_with_inputs()
        return var

    acc_rejected = np.empty(n, dtype=np.bool_)
    acc_var = acc_variance(acc_in, p.acc_motion_ms2, p.acc_lever_arm_m, acc, acc_rejected, kept.arrays["var"])
    # the tilt pass's own motion terms (same flags: they depend on the deviation from g only)
    acc_var_tilt = acc_var
    if tilt_own:
        acc_var_tilt = acc_variance(
            acc, p.tilt_acc_motion_ms2, p.tilt_acc_lever_arm_m, acc, np.empty(n, dtype=np.bool_),
            kept.arrays["var_tilt"],
        )  # fmt: skip

    mag_rejected = None
    if has_mag:
        from .rejection import mag_inconsistent

        raw_acc = np.asarray(inputs.acc, dtype=float)
        mag_rejected = mag_inconsistent(inputs.time_ns, gyr, raw_acc, mag, rest, mag_norm, p)
        if mag_rejected is not None and mag_rejected.any():
            mag = mag.copy() if mag is mag_in else mag
            mag[mag_rejected] = np.nan

    done_with_inputs()
    colour_m = max(1.0, 2.0 * p.mag_corr_s / med_dt)
    prm = np.zeros(K.N_PARAMS)
    prm[K.P_Q_ANGLE] = p.gyr_noise_density_rad_s_sqrt_hz**2
    prm[K.P_Q_ANGLE_RATE] = p.gyr_rate_noise_sqrt_s**2
    prm[K.P_Q_BIAS] = p.gyr_bias_walk_rad_s_sqrt_s**2
    prm[K.P_ZR_VAR] = p.gyr_noise_density_rad_s_sqrt_hz**2 / med_dt
    prm[K.P_MAG_VAR] = p.mag_noise_ut**2 * colour_m
    prm[K.P_MAG_NORM_REF] = mag_norm if has_mag else 1.0
    prm[K.P_MAG_DIP_REF] = mag_dip * DEG if has_mag else 0.0
    prm[K.P_MAG_NORM_TOL] = p.mag_norm_tol_ut
    prm[K.P_MAG_DIP_TOL] = p.mag_dip_tol_deg * DEG
    prm[K.P_MAG_MIN_H] = p.mag_min_horizontal_ut
    prm[K.P_MAG_TILT_COUPLING] = 0.0

    m0 = max(1, int(round(p.init_window_s * fs)))
    a0 = acc[:m0].mean(axis=0)
    mag0 = None
    if has_mag:
        mrows = mag[:m0][np.isfinite(mag[:m0]).all(axis=1)]
        if len(mrows) == 0:
            first = int(np.argmax(np.isfinite(mag).all(axis=1)))
            mrows = mag[first : first + 1]
        mag0 = mrows.mean(axis=0)
    q0 = _triad(a0, mag0)
    P0 = np.zeros((6, 6))
    s0 = (p.init_angle_sigma_deg * DEG) ** 2
    P0[0, 0] = P0[1, 1] = P0[2, 2] = s0
    P0[3, 3] = P0[4, 4] = P0[5, 5] = p.gyr_bias_init_rad_s**2
    return Prepared(
        gyr=gyr,
        acc=acc,
        mag=np.ascontiguousarray(mag),
        dt=dt,
        acc_var=acc_var,
        acc_var_tilt=acc_var_tilt,
        rest=np.ascontiguousarray(rest),
        prm=prm,
        q0=np.asarray(q0, dtype=float),
        b0=np.zeros(3),
        P0=P0,
        has_mag=has_mag,
        gravity_ms2=g,
        mag_norm_ut=mag_norm,
        mag_dip_deg=mag_dip,
        acc_rejected=acc_rejected,
        mag_rejected=mag_rejected,
        sample_delay_s=delay_for(p.sample_delay_s, inputs.sample_delay_s),
        epoch=max(1, int(round(p.update_period_s * fs))),
        kept=kept,
    )


def _with_coupling(pr: Prepared, coupling: float) -> Prepared:
    prm = pr.prm.copy()
    prm[K.P_MAG_TILT_COUPLING] = coupling
    return dataclasses.replace(pr, prm=prm)
