"""The smoother's outputs: epoch values to samples, heading and tilt composed, Euler σ, the record.

:func:`_orientation` builds the :class:`~omotion.records.Orientation` of the two passes (the numba
:func:`~omotion.fusion._smoother_kernels.finish_kernel`, whose numpy versions are
:func:`compose_heading_tilt` and :func:`euler_sigma_deg`) and applies the σ rule of
:mod:`omotion.fusion.uncertainty`.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ...conventions import DEG, quat_conj, quat_mul, quat_normalize
from ...conventions import euler_sigma_deg as euler_sigma_deg  # moved there (one owner), re-exported
from ...records import Orientation
from .. import _smoother_kernels as K
from ..base import FusionInputs
from ..flags import FLAG_ACC_REJECTED, FLAG_MAG_DISTURBED, FLAG_REST
from ..uncertainty import SigmaModelParams, apply_sigma_model
from .params import SmootherParams
from .passes import PassResult
from .preparation import Prepared
from .threads import _parallel


def sample_cov(n: int, epoch: int, cov_ep: np.ndarray) -> np.ndarray:
    """(N, ...) per-sample values of the per-epoch ``cov_ep`` (E, ...): linear interpolation between
    the epochs ``k_e = min(e·epoch, n-1)`` around each sample (what :func:`K.finish_kernel` does).
    """
    k_ep = K.epoch_samples(n, epoch)
    k = np.arange(n)
    e1 = np.clip(np.searchsorted(k_ep, k), 0, len(k_ep) - 1)
    e0 = np.maximum(e1 - 1, 0)
    span = np.where(k_ep[e1] > k_ep[e0], k_ep[e1] - k_ep[e0], 1)
    a = np.where(e1 > e0, (k - k_ep[e0]) / span, 0.0).reshape((n,) + (1,) * (cov_ep.ndim - 1))
    return (1.0 - a) * cov_ep[e0] + a * cov_ep[e1]


def epoch_nis(innov: np.ndarray, sinv: np.ndarray) -> np.ndarray:
    """(E, 2) normalised innovation squared per epoch, per scalar update: column 0 the mean over the
    acc updates (slots 0, 1), column 1 the heading update (slot 2); NaN where there was none.
    ``innov``, ``sinv`` (E, 6) as stored by the forward kernel (``sinv`` = 0: no update).
    """
    used = sinv[:, :3] > 0.0
    nu = np.where(used, innov[:, :3], 0.0)  # innov is not written where there was no update
    nis = nu * nu * sinv[:, :3]
    out = np.full((len(innov), 2), np.nan)
    na = used[:, 0].astype(int) + used[:, 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(used[:, 0], nis[:, 0], 0.0) + np.where(used[:, 1], nis[:, 1], 0.0)
        out[:, 0] = np.where(na > 0, acc, np.nan) / na
    out[:, 1] = np.where(used[:, 2], nis[:, 2], np.nan)
    return out


def sample_epoch(n: int, epoch: int) -> np.ndarray:
    """(N,) index of the epoch whose update follows each sample (sample k belongs to the epoch
    ``ceil(k / epoch)``, the block that ends at ``min(e·epoch, n-1)``).
    """
    k = np.arange(n)
    return np.minimum((k + epoch - 1) // epoch, K.n_epochs(n, epoch) - 1)


def _orientation(
    name: str,
    inputs: FusionInputs,
    pr: Prepared,
    tilt: PassResult,
    params: SmootherParams,
    heading: PassResult | None = None,
) -> Orientation:
    """Build the record of the passes; with ``heading`` its heading is composed onto ``tilt``'s
    inclination (the epoch covariances interpolated to the samples by the finish kernel).

    Takes over the passes' quaternion buffers (sets ``tilt.q`` and ``heading.q`` to None): the
    result's quaternion is written over ``tilt.q`` (the kernel reads each sample before it writes
    it), ``heading.q`` is released once composed, and the σ rule works in place on the new record.
    """
    q_t = tilt.q
    n = len(q_t)
    compose = heading is not None
    q = q_t
    cov = np.empty((n, 9))
    eul = np.empty((n, 3))
    sig = np.empty((n, 3))
    qh, ch = (heading.q, heading.cov_ep) if compose else (q_t, tilt.cov_ep)
    cov_t = tilt.cov_ep
    outs = (q, cov, eul, sig)
    tilt.q = None
    if compose:
        heading.q = None

    def finish(lo: int, hi: int) -> None:
        K.finish_kernel(
            qh[lo:hi],
            ch,
            q_t[lo:hi],
            cov_t,
            compose,
            pr.epoch,
            lo,
            n,
            1.0 / DEG,
            params.sigma_scale,
            *(o[lo:hi] for o in outs),
        )

    if _parallel(n):  # independent per sample: two halves on two cores (the kernel releases the GIL)
        h = n // 2
        with ThreadPoolExecutor(max_workers=2) as ex:
            fut = ex.submit(finish, h, n)
            finish(0, h)
            fut.result()
    else:
        finish(0, n)
    qh = q_t = None  # the heading pass's quaternions are free from here on
    if not pr.has_mag:
        eul[:, 2] = np.nan
        sig[:, 2] = np.nan
    main = heading if compose else tilt  # the magnetometer's flags and diagnostics
    acc_rej = (tilt.flags & K.BIT_ACC_UNUSED).astype(bool)
    if pr.acc_rejected is not None:
        acc_rej |= pr.acc_rejected
    flags = {
        FLAG_ACC_REJECTED: acc_rej,
        FLAG_MAG_DISTURBED: (main.flags & K.BIT_MAG_DISTURBED).astype(bool)
        if pr.mag_rejected is None
        else (main.flags & K.BIT_MAG_DISTURBED).astype(bool) | pr.mag_rejected,
        FLAG_REST: pr.rest.copy(),
    }
    diag = main.diag
    diagnostics = {
        "acc_innovation_rad": diag[:, :2],
        "mag_innovation_rad": diag[:, 2],
        "mag_dip_deviation_rad": diag[:, 3],
        "mag_used": (main.flags & K.BIT_MAG_USED).astype(bool),
    }
    # per sample, the value of its epoch: acc from the pass whose tilt is the result, heading
    # from the coupled pass (NaN: no such update in that epoch)
    ep = sample_epoch(n, pr.epoch)
    diagnostics["acc_nis"] = tilt.nis[ep, 0]
    diagnostics["mag_nis"] = main.nis[ep, 1]
    if main.heading_correction_ep is not None and pr.has_mag:
        # the backward pass's correction of the forward heading, interpolated between its epochs as
        # the covariance is (the σ rule's heading term; float32: a diagnostic, half the memory)
        diagnostics["heading_correction_rad"] = sample_cov(n, pr.epoch, main.heading_correction_ep).astype(
            np.float32
        )
    info = dataclasses.asdict(params)
    # references actually used (None without a magnetometer: strict JSON has no NaN)
    info.update(
        gravity_ms2=pr.gravity_ms2,
        mag_norm_ref_ut=pr.mag_norm_ut if pr.has_mag else None,
        mag_dip_ref_deg=pr.mag_dip_deg if pr.has_mag else None,
        sample_delay_used_s=pr.sample_delay_s,
    )
    o = Orientation(
        filter=name,
        time_ns=np.asarray(inputs.time_ns),
        quat=q,
        euler_deg=eul,
        sigma_deg=sig,
        cov_rad2=cov.reshape(n, 3, 3),
        gyro_bias_rad_s=main.b,
        flags=flags,
        diagnostics=diagnostics,
        heading_available=pr.has_mag,
        params=info,
    )
    # the σ rule (uncertainty calibration; the estimates above are final)
    return apply_sigma_model(
        o,
        pr.mag if pr.has_mag else None,
        float(inputs.sample_rate_hz),
        sigma_model(params),
        gyr=pr.gyr,
        in_place=True,
    )


def sigma_model(params: SmootherParams) -> SigmaModelParams:
    """The σ rule's parameters held in ``params`` (its ``sigma_*`` keys after ``sigma_scale``)."""
    return SigmaModelParams(
        heading_scale=params.sigma_heading_scale,
        tilt_scale=params.sigma_tilt_scale,
        residual_gain=params.sigma_residual_gain,
        residual_lowpass_s=params.sigma_residual_lowpass_s,
        residual_window_s=params.sigma_residual_window_s,
        floor_deg=params.sigma_floor_deg,
        correction_gain=params.sigma_correction_gain,
        correction_window_s=params.sigma_correction_window_s,
        tilt_rate_s=params.sigma_tilt_rate_s,
        rate_window_s=params.sigma_rate_window_s,
    )


def compose_heading_tilt(
    q_heading: np.ndarray, cov_heading: np.ndarray, q_tilt: np.ndarray, cov_tilt: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Orientation with the heading of ``q_heading`` and the inclination of ``q_tilt``.

    Parameters
    ----------
    q_heading, q_tilt : (N, 4) wxyz sensor → ENU.
    cov_heading, cov_tilt : (N, 3, 3) earth-frame attitude covariances, rad².

    Returns
    -------
    q : (N, 4) ``Rz(φ) ⊗ q_tilt`` with φ the rotation about up of ``q_heading ⊗ q_tilt⁻¹`` (a
    rotation about the vertical leaves the inclination unchanged).
    cov : (N, 3, 3) with the tilt variances of ``cov_tilt``, the heading variance of
    ``cov_heading`` and the correlations of ``cov_heading`` (positive definite by construction).
    """
    d = quat_mul(q_heading, quat_conj(q_tilt))
    phi = 2.0 * np.arctan2(d[:, 3], d[:, 0])
    twist = np.stack([np.cos(0.5 * phi), np.zeros_like(phi), np.zeros_like(phi), np.sin(0.5 * phi)], axis=1)
    q = quat_normalize(quat_mul(twist, q_tilt))
    sd_h = np.sqrt(np.clip(np.einsum("nii->ni", cov_heading), 1e-300, None))
    sd_t = np.sqrt(np.clip(np.einsum("nii->ni", cov_tilt), 1e-300, None))
    corr = cov_heading / (sd_h[:, :, None] * sd_h[:, None, :])
    sd = np.concatenate([sd_t[:, :2], sd_h[:, 2:]], axis=1)
    return q, corr * sd[:, :, None] * sd[:, None, :]
