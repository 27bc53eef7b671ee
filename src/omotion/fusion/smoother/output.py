"""The smoother's outputs: epoch values to samples, heading and tilt composed, Euler σ, the record.

:func:`_orientation` builds the :class:`~omotion.records.Orientation` of the two passes (the numba
:func:`~omotion.fusion._smoother_kernels.finish_kernel`, whose numpy versions are
:func:`compose_heading_tilt` and :func:`euler_sigma_deg`) and applies the σ rule of
:mod:`omotion.fusion.uncertainty`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np

from ..._spill import release_rows
from ...conventions import DEG, quat_conj, quat_mul, quat_normalize
from ...conventions import euler_sigma_deg as euler_sigma_deg  # moved there (one owner), re-exported
from ...records import Orientation
from .. import _smoother_kernels as K
from ..base import FusionInputs
from ..flags import FLAG_ACC_REJECTED, FLAG_MAG_DISTURBED, FLAG_REST
from ..uncertainty import SigmaModelParams, SigmaTerms, apply_sigma_model, sigma_block, sigma_terms
from .latency import advance
from .params import SmootherParams
from .passes import PassResult
from .preparation import Prepared
from .threads import in_halves


def sample_cov(n: int, epoch: int, cov_ep: np.ndarray, lo: int = 0, hi: int | None = None) -> np.ndarray:
    """(N, ...) per-sample values of the per-epoch ``cov_ep`` (E, ...): linear interpolation between
    the epochs ``k_e = min(e·epoch, n-1)`` around each sample (what :func:`K.finish_kernel` does);
    with ``lo``, ``hi`` the samples ``lo .. hi - 1`` of the N only (element-wise: the same values).
    """
    hi = n if hi is None else hi
    k_ep = K.epoch_samples(n, epoch)
    k = np.arange(lo, hi)
    e1 = np.clip(np.searchsorted(k_ep, k), 0, len(k_ep) - 1)
    e0 = np.maximum(e1 - 1, 0)
    span = np.where(k_ep[e1] > k_ep[e0], k_ep[e1] - k_ep[e0], 1)
    a = np.where(e1 > e0, (k - k_ep[e0]) / span, 0.0).reshape((hi - lo,) + (1,) * (cov_ep.ndim - 1))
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


def sample_epoch(n: int, epoch: int, lo: int = 0, hi: int | None = None) -> np.ndarray:
    """(N,) index of the epoch whose update follows each sample (sample k belongs to the epoch
    ``ceil(k / epoch)``, the block that ends at ``min(e·epoch, n-1)``); with ``lo``, ``hi`` of the
    samples ``lo .. hi - 1`` only.
    """
    k = np.arange(lo, n if hi is None else hi)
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
    _advance(pr, tilt, heading)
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

    in_halves(finish, n)  # independent per sample: two halves on two cores (the kernel releases the GIL)
    qh = q_t = None  # the heading pass's quaternions are free from here on
    if not pr.has_mag:
        eul[:, 2] = np.nan
        sig[:, 2] = np.nan
    main = heading if compose else tilt  # the magnetometer's flags and diagnostics
    flags, diagnostics = _flags_diagnostics(pr, tilt, main, n, 0, n)
    info = _info(params, pr)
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


def _advance(pr: Prepared, *passes: PassResult | None) -> None:
    """The passes' whole quaternions advanced in place by the sample delay (:mod:`.latency`)."""
    for p in passes:
        if p is not None:
            advance(p.q, pr.gyr, pr.rest_bias, pr.sample_delay_s)


def _info(params: SmootherParams, pr: Prepared) -> dict:
    """The record's ``params``: the parameters and the references actually used."""
    info = dataclasses.asdict(params)
    # references actually used (None without a magnetometer: strict JSON has no NaN)
    info.update(
        gravity_ms2=pr.gravity_ms2,
        mag_norm_ref_ut=pr.mag_norm_ut if pr.has_mag else None,
        mag_dip_ref_deg=pr.mag_dip_deg if pr.has_mag else None,
        sample_delay_used_s=pr.sample_delay_s,
    )
    return info


def _flags_diagnostics(
    pr: Prepared,
    tilt: PassResult,
    main: PassResult,
    n: int,
    lo: int,
    hi: int,
    heading_correction: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The record's flags and diagnostics of the samples ``lo .. hi - 1`` of the N (views of the
    passes' arrays where they are theirs; ``heading_correction`` (N,) float32 when already computed).
    """
    tf, mf = tilt.flags[lo:hi], main.flags[lo:hi]
    acc_rej = (tf & K.BIT_ACC_UNUSED).astype(bool)
    if pr.acc_rejected is not None:
        acc_rej |= pr.acc_rejected[lo:hi]
    flags = {
        FLAG_ACC_REJECTED: acc_rej,
        FLAG_MAG_DISTURBED: (mf & K.BIT_MAG_DISTURBED).astype(bool)
        if pr.mag_rejected is None
        else (mf & K.BIT_MAG_DISTURBED).astype(bool) | pr.mag_rejected[lo:hi],
        FLAG_REST: pr.rest[lo:hi].copy(),
    }
    diag = main.diag[lo:hi]
    diagnostics = {
        "acc_innovation_rad": diag[:, :2],
        "mag_innovation_rad": diag[:, 2],
        "mag_dip_deviation_rad": diag[:, 3],
        "mag_used": (mf & K.BIT_MAG_USED).astype(bool),
    }
    # per sample, the value of its epoch: acc from the pass whose tilt is the result, heading
    # from the coupled pass (NaN: no such update in that epoch)
    ep = sample_epoch(n, pr.epoch, lo, hi)
    diagnostics["acc_nis"] = tilt.nis[ep, 0]
    diagnostics["mag_nis"] = main.nis[ep, 1]
    if main.heading_correction_ep is not None and pr.has_mag:
        # the backward pass's correction of the forward heading, interpolated between its epochs as
        # the covariance is (the σ rule's heading term; float32: a diagnostic, half the memory)
        if heading_correction is not None:
            diagnostics["heading_correction_rad"] = heading_correction[lo:hi]
        else:
            diagnostics["heading_correction_rad"] = sample_cov(
                n, pr.epoch, main.heading_correction_ep, lo, hi
            ).astype(np.float32)
    return flags, diagnostics


def _orientation_blocks(
    name: str,
    inputs: FusionInputs,
    pr: Prepared,
    tilt: PassResult,
    params: SmootherParams,
    heading: PassResult | None = None,
    block: int = 1 << 16,
) -> Iterator[Orientation]:
    """:func:`_orientation` in consecutive blocks of ``block`` samples (the last shorter): the same
    record joined, bit for bit (tests/fusion/test_smoother_blocks.py), made one block at a time
    from the passes' per-sample quaternions and flags and their per-epoch results: nothing of the
    output is held whole (neither the (N, 3, 3) covariance, the (N, 3) angles and σ, the per-sample
    diagnostics, nor the composed quaternion), and the passes' spilled pages of a block are released
    once the block has been taken (:meth:`PassResult.release`).

    The σ rule is per sample (:func:`~omotion.fusion.uncertainty.sigma_block`) unless one of its
    windowed terms is on (residual ρ², correction κ², horizontal rate ω_h²: not by default), which
    need the whole quaternion: then :func:`_orientation_two_sweeps`. A σ rule that is off (its
    identity) keeps the kernel's σ: the record is then made whole and given in views.
    """
    sm = sigma_model(params)
    if sm.identity:
        o = _orientation(name, inputs, pr, tilt, params, heading=heading)
        yield from _views(o, block)
        return
    if (sm.residual_gain > 0.0 and pr.has_mag) or sm.correction_gain > 0.0 or sm.tilt_rate_s > 0.0:
        yield from _orientation_two_sweeps(name, inputs, pr, tilt, params, heading, block)
        return
    n = len(tilt.q)
    block = max(1, int(block))
    compose = heading is not None
    main = heading if compose else tilt
    ch = heading.cov_ep if compose else tilt.cov_ep
    terms = SigmaTerms(None, None, None)  # the rule's windowed terms are off (above)
    info = _info(params, pr)
    t = np.asarray(inputs.time_ns)
    m_ep = pr.epoch
    done, done_ep = 0, 0  # what the previous blocks released from (pages shared with the next stay)
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        m = hi - lo
        q = advance(tilt.q[lo:hi].copy(), pr.gyr, pr.rest_bias, pr.sample_delay_s, lo)  # the result's
        qh = advance(heading.q[lo:hi].copy(), pr.gyr, pr.rest_bias, pr.sample_delay_s, lo) if compose else q
        c, eul, sig = np.empty((m, 9)), np.empty((m, 3)), np.empty((m, 3))

        def finish(a: int, b: int, q=q, qh=qh, c=c, eul=eul, sig=sig, lo=lo) -> None:
            # the composed quaternion over the tilt pass's (each sample read before it is written)
            K.finish_kernel(
                qh[a:b], ch, q[a:b], tilt.cov_ep, compose, m_ep, lo + a, n, 1.0 / DEG, params.sigma_scale,
                q[a:b], c[a:b], eul[a:b], sig[a:b],
            )  # fmt: skip

        in_halves(finish, m)  # as _orientation
        del qh
        if not pr.has_mag:
            eul[:, 2] = np.nan
        yield _block_record(name, pr, info, tilt, main, t, n, lo, hi, terms, c, q, eul, sm)
        del c
        # taken: the passes' pages of this block (and of the epochs before its last) leave the process,
        # and the recording's rates the advance read (when spilled: omotion.runinput)
        e_hi = hi // m_ep
        for p in (tilt, heading):
            if p is not None:
                p.release(done, hi, done_ep, e_hi)
        release_rows(pr.gyr, done, hi + 1)
        done, done_ep = lo, max(0, e_hi - 1)


def _orientation_two_sweeps(
    name: str,
    inputs: FusionInputs,
    pr: Prepared,
    tilt: PassResult,
    params: SmootherParams,
    heading: PassResult | None,
    block: int,
) -> Iterator[Orientation]:
    """:func:`_orientation_blocks` when the σ rule's windowed terms are on: two sweeps of the finish
    kernel. The first writes the composed quaternion (over the tilt pass's, as :func:`_orientation`)
    and the Euler angles of every sample, which those terms need whole
    (:func:`~omotion.fusion.uncertainty.sigma_terms`); the second gives each block's covariance
    again (the kernel's covariance depends on the epochs and the sample's index only, not on the
    quaternions it is given), then the rule per block (:func:`~omotion.fusion.uncertainty.sigma_block`).
    """
    sm = sigma_model(params)
    _advance(pr, tilt, heading)
    q_t = tilt.q
    n = len(q_t)
    block = max(1, int(block))
    compose = heading is not None
    q = q_t
    eul = np.empty((n, 3))
    qh, ch = (heading.q, heading.cov_ep) if compose else (q_t, tilt.cov_ep)
    cov_t = tilt.cov_ep
    tilt.q = None
    if compose:
        heading.q = None

    def finish(lo: int, hi: int) -> None:  # sweep 1: q and the angles; the covariance and σ scratch
        m = max(1, min(block, hi - lo))
        cov_s, sig_s = np.empty((m, 9)), np.empty((m, 3))
        for a in range(lo, hi, m):
            b = min(hi, a + m)
            K.finish_kernel(
                qh[a:b], ch, q_t[a:b], cov_t, compose, pr.epoch, a, n, 1.0 / DEG, params.sigma_scale,
                q[a:b], cov_s[: b - a], eul[a:b], sig_s[: b - a],
            )  # fmt: skip

    in_halves(finish, n)  # as _orientation
    qh = q_t = None
    if not pr.has_mag:
        eul[:, 2] = np.nan
    main = heading if compose else tilt
    hc = None
    if main.heading_correction_ep is not None and pr.has_mag:
        hc = np.empty(n, np.float32)
        for a in range(0, n, block):
            hc[a : a + block] = sample_cov(n, pr.epoch, main.heading_correction_ep, a, min(n, a + block))
    used = None
    if sm.residual_gain > 0.0 and pr.has_mag:
        used = (main.flags & K.BIT_MAG_USED).astype(bool)
    terms = sigma_terms(
        q, {"mag_used": used, "heading_correction_rad": hc}, main.b, pr.mag if pr.has_mag else None,
        float(inputs.sample_rate_hz), sm, gyr=pr.gyr, heading_available=pr.has_mag,
    )  # fmt: skip
    del used
    info = _info(params, pr)
    t = np.asarray(inputs.time_ns)
    m = min(block, n)
    qs, es, ss = np.empty((m, 4)), np.empty((m, 3)), np.empty((m, 3))
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        c = np.empty((hi - lo, 9))
        # sweep 2: the block's covariance (the quaternions given and the angles written are unused)
        K.finish_kernel(
            q[lo:hi], ch, q[lo:hi], cov_t, compose, pr.epoch, lo, n, 1.0 / DEG, params.sigma_scale,
            qs[: hi - lo], c, es[: hi - lo], ss[: hi - lo],
        )  # fmt: skip
        yield _block_record(name, pr, info, tilt, main, t, n, lo, hi, terms, c, q[lo:hi], eul[lo:hi], sm, hc)
        del c


def _block_record(
    name, pr, info, tilt, main, t, n: int, lo: int, hi: int, terms, c, q, eul, sm, hc=None
) -> Orientation:
    """Samples ``lo:hi`` as a record: the block's covariance ``c`` (m, 9) through the σ rule, the
    heading's σ NaN without a magnetometer, its flags and diagnostics (both output paths).
    """
    cov, sig = sigma_block(terms, lo, c.reshape(hi - lo, 3, 3), q, eul, sm)
    if not pr.has_mag:
        sig[:, 2] = np.nan
    flags, diagnostics = _flags_diagnostics(pr, tilt, main, n, lo, hi, hc)
    return Orientation(
        filter=name,
        time_ns=t[lo:hi],
        quat=q,
        euler_deg=eul,
        sigma_deg=sig,
        cov_rad2=cov,
        gyro_bias_rad_s=None if main.b is None else main.b[lo:hi],
        flags=flags,
        diagnostics=diagnostics,
        heading_available=pr.has_mag,
        params=info,
    )


def _views(o: Orientation, block: int) -> Iterator[Orientation]:
    """``o`` as consecutive blocks of ``block`` samples (views of its arrays)."""
    n = len(o.time_ns)
    for lo in range(0, max(n, 1), block):
        hi = min(n, lo + block)
        yield dataclasses.replace(
            o,
            time_ns=o.time_ns[lo:hi],
            quat=o.quat[lo:hi],
            euler_deg=o.euler_deg[lo:hi],
            sigma_deg=None if o.sigma_deg is None else o.sigma_deg[lo:hi],
            cov_rad2=None if o.cov_rad2 is None else o.cov_rad2[lo:hi],
            gyro_bias_rad_s=None if o.gyro_bias_rad_s is None else o.gyro_bias_rad_s[lo:hi],
            flags={k: v[lo:hi] for k, v in o.flags.items()},
            diagnostics={k: v[lo:hi] for k, v in o.diagnostics.items()},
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
