"""The forward and backward passes of the smoother over the prepared inputs, and the records they keep.

:func:`_forward_arrays` runs :func:`~omotion.fusion._smoother_kernels.forward_kernel` and keeps, per
sample, the nominal quaternion (the buffer the backward pass then overwrites with the smoothed one)
and the flags, and per epoch the filtered state, covariance and the scalar updates the backward pass
reads; :func:`_backward_arrays` runs the adjoint (modified Bryson–Frazier) pass over them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..._spill import _Store, release_rows
from .. import _smoother_kernels as K
from .preparation import Prepared


@dataclass
class PassResult:
    """What one pass (forward, then backward when smoothing) hands to the output stage.

    Mutable on purpose: the output stage takes over ``q`` (its buffer becomes the result's
    quaternion, or is released) and sets it to None, so a long session does not hold the passes'
    quaternions beside the result's.

    Attributes
    ----------
    q : (N, 4) wxyz sensor → ENU, the smoothed (or filtered) quaternion per sample, or None once taken.
    b : (N, 3) the gyro bias per sample, rad/s, or None (the tilt pass of a run with a magnetometer).
    cov_ep : (E, 9) the attitude block of the covariance per epoch, earth frame, rad², row-major.
    flags : (N,) int8, the forward kernel's bits (``_smoother_kernels.BIT_*``).
    diag : (N, 4) acc innovation x, y, heading innovation, dip deviation (rad), or None.
    nis : (E, 2) normalised innovation squared per epoch (acc, heading; :func:`epoch_nis`).
    heading_correction_ep : (E,) rad, the backward pass's correction of the forward pass's heading at
        each epoch (rotation about up of smoothed ⊗ filtered⁻¹), None without a backward pass: the
        σ rule's observable of the heading error (:mod:`omotion.fusion.uncertainty`).
    samples, epochs : the :class:`_Store` of the per-sample arrays (``q``, ``b``, ``flags``,
        ``diag``) and of the per-epoch results (``cov_ep``, ``nis``, ``heading_correction_ep``), or
        None: the output stage releases their spilled pages block by block as it is done with them.
    """

    q: np.ndarray | None
    b: np.ndarray | None
    cov_ep: np.ndarray
    flags: np.ndarray
    diag: np.ndarray | None
    nis: np.ndarray
    heading_correction_ep: np.ndarray | None = None
    samples: _Store | None = None
    epochs: _Store | None = None

    def release(self, lo: int, hi: int, e_lo: int, e_hi: int) -> None:
        """Release the spilled pages of the samples ``lo .. hi - 1`` and the epochs ``e_lo .. e_hi - 1``."""
        if self.samples is not None:
            self.samples.release(lo, hi)
        if self.epochs is not None:
            self.epochs.release(e_lo, e_hi)


# --------------------------------------------------------------------------------------------------
# Runs
# --------------------------------------------------------------------------------------------------


_TRIU_I = np.array([i for i, _ in K.TRIU])
_TRIU_J = np.array([j for _, j in K.TRIU])
# packed index of each entry of the 3×3 attitude block, row-major
_ATT_FROM_PACKED = np.array([K.TRIU.index((min(i, j), max(i, j))) for i in range(3) for j in range(3)])


def unpack_cov(packed: np.ndarray) -> np.ndarray:
    """(E, 21) upper triangles as stored by the forward kernel → (E, 6, 6) symmetric matrices."""
    full = np.empty((len(packed), 6, 6))
    full[:, _TRIU_I, _TRIU_J] = packed
    full[:, _TRIU_J, _TRIU_I] = packed
    return full


# the stored Kalman gains (only the backward pass reads them) in single precision: 72 B less per
# sample and pass; the smoothed estimates change by < 1e-6 rad (tests compare with the float64 classic RTS)
_GAIN_DTYPE = np.float32
# the stored filtered covariances, same reasoning (the float64 path is what the sample-by-sample
# test against the reference checks; the smoother test compares this one with the classic RTS)
_STORE_COV_DTYPE = np.float32


#: epochs per call of the forward and backward kernels: after each call the spilled records of its
#: epochs (and the spilled per-sample arrays of its samples) are released from this process's memory
#: (4 096 epochs: 6.8 min at 100 Hz, ~2 MB of records and ~4 MB of per-sample arrays a pass; measured
#: against 16 384 in docs/decisions.md, "The filters' stages at a day, part 2")
CHUNK_EPOCHS = 4096
_EPOCH_FIELDS = ("qe", "be", "P", "x", "G", "gain", "innov", "sinv", "hvec")


class _EpochRecords(_Store):
    """The per-epoch records of one pass (``qe``, ``be``, ``P``, ``x``, ``G``, ``gain``, ``innov``,
    ``sinv``, ``hvec``; see :func:`_forward_arrays`): a :class:`_Store`, ``sinv`` and ``hvec``
    starting at 0 (the kernel writes them only where there was an update).
    """

    def __init__(self, n_ep: int, cov_dtype) -> None:
        f8 = np.dtype(np.float64)
        super().__init__(
            {
                "qe": ((n_ep, 4), f8),
                "be": ((n_ep, 3), f8),
                "P": ((n_ep, 21), np.dtype(cov_dtype)),
                "x": ((n_ep, 6), f8),
                "G": ((n_ep, 9), f8),
                "gain": ((n_ep, 6, 6), np.dtype(_GAIN_DTYPE)),
                "innov": ((n_ep, 6), f8),
                "sinv": ((n_ep, 6), f8),
                "hvec": ((n_ep, 2), f8),
            },
            zeros=("sinv", "hvec"),
        )


def _chunk_samples(n: int, m: int, e_lo: int, e_hi: int) -> tuple[int, int]:
    """The samples ``lo .. hi - 1`` the forward kernel integrates for the epochs ``e_lo .. e_hi - 1``
    (epoch e ends at ``min(e·m, n-1)``).
    """
    lo = 0 if e_lo == 0 else min((e_lo - 1) * m, n - 1) + 1
    return lo, min((e_hi - 1) * m, n - 1) + 1


def _forward_arrays(
    pr: Prepared,
    cov_dtype=np.float64,
    per_sample: bool = True,
    after_chunk: Callable[[int, int, dict[str, np.ndarray]], None] | None = None,
) -> dict[str, Any]:
    """Run the forward kernel (epochs of ``pr.epoch`` samples, see :func:`K.forward_kernel`).

    Per sample: ``q`` (N, 4) nominal (filtered at epoch samples), ``b`` (N, 3), ``flags`` (N,),
    ``diag`` (N, 4), in a :class:`_Store` under ``samples`` (in memory or spilled). Per epoch:
    ``qe`` (E, 4), ``be`` (E, 3), ``P`` (E, 21) packed (see :func:`unpack_cov`) stored as
    ``cov_dtype`` (the kernel computes in float64 either way), ``x``, ``G``, and the update records
    the backward pass reads (an :class:`_EpochRecords` under ``records``). Without ``per_sample`` the
    per-sample ``b`` and ``diag`` are not computed (None). The kernel runs over
    :data:`CHUNK_EPOCHS` epochs at a time, the state handed from one call to the next (the same
    values as one call: tested); after each call ``after_chunk(e_lo, e_hi, records)`` (what is
    derived per epoch from the records while they are resident) and the spilled pages of the call's
    epochs and samples are released.
    """
    n = len(pr.gyr)
    e = K.n_epochs(n, pr.epoch)
    f8 = np.dtype(np.float64)
    m = n if per_sample else 0
    samples = _Store(
        {"q": ((n, 4), f8), "b": ((m, 3), f8), "flags": ((n,), np.dtype(np.int8)), "diag": ((m, 4), f8)}
    )
    q, b, fl, diag = (samples.arrays[k] for k in ("q", "b", "flags", "diag"))
    rec = _EpochRecords(e, cov_dtype)
    ep = rec.arrays
    # the running state (the kernel overwrites it): copies, the Prepared record stays as it is
    q0 = np.array(pr.q0, dtype=float)
    b0 = np.array(pr.b0, dtype=float)
    P0 = np.array(pr.P0, dtype=float)
    # each release starts at the previous chunk's first row: the page a chunk shares with the one
    # before (which that one's release had to keep) goes too
    e_done = s_done = 0
    for lo in range(0, e, CHUNK_EPOCHS):
        hi = min(e, lo + CHUNK_EPOCHS)
        K.forward_kernel(
            pr.gyr,
            pr.acc,
            pr.mag,
            pr.dt,
            pr.acc_var,
            pr.rest,
            q0,
            b0,
            P0,
            pr.prm,
            pr.epoch,
            lo,
            hi,
            q,
            b,
            fl,
            diag,
            *(ep[k] for k in _EPOCH_FIELDS),
        )
        if after_chunk is not None:
            after_chunk(lo, hi, ep)
        rec.release(e_done, hi)
        s_lo, s_hi = _chunk_samples(n, pr.epoch, lo, hi)
        samples.release(s_done, s_hi)
        if pr.kept is not None:  # the prepared acc and its variances of these samples (.preparation)
            pr.kept.release(s_done, s_hi)
        for a in (pr.gyr, pr.mag, pr.dt):  # the recording's, when spilled (omotion.runinput)
            release_rows(a, s_done, s_hi)
        e_done, s_done = lo, s_lo
    return {
        "q": q,
        "b": b if per_sample else None,
        "flags": fl,
        "diag": diag if per_sample else None,
        "records": rec,
        "samples": samples,
        **ep,
    }


def _backward_arrays(
    pr: Prepared,
    fw: dict[str, Any],
    in_place: bool = False,
    with_bias: bool = True,
    after_chunk: Callable[[int, int], None] | None = None,
    cov_ep: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Run the backward kernel: per-sample smoothed ``q`` (N, 4), ``b`` (N, 3) (None without
    ``with_bias``), per-epoch ``cov_ep`` (E, 9) (per sample: :func:`sample_cov`; written into the
    given array when there is one).
    With ``in_place`` they overwrite the forward pass's per-sample ``fw["q"]``, ``fw["b"]`` (the
    kernel reads each nominal quaternion before it writes the smoothed one there; never the bias).
    Runs over :data:`CHUNK_EPOCHS` epochs at a time from the last, the adjoint handed over; after
    each call ``after_chunk(e_lo, e_hi)``, then the spilled pages of its epochs and samples released.
    """
    n = len(pr.gyr)
    qs = fw["q"] if in_place else np.empty((n, 4))
    bs = (fw["b"] if in_place else np.empty((n, 3))) if with_bias else np.empty((0, 3))
    e = len(fw["qe"])
    ce = np.empty((e, 9)) if cov_ep is None else cov_ep
    lam, Lam, carry = np.zeros(6), np.zeros((6, 6)), np.zeros(6)
    rec = fw.get("records")
    samples = fw.get("samples") if in_place else None
    e_done, s_done = e, n  # each release ends at the previous (later) chunk's last row, as forward
    for hi in range(e, 0, -CHUNK_EPOCHS):
        lo = max(0, hi - CHUNK_EPOCHS)
        K.backward_kernel(
            pr.epoch,
            lo,
            hi,
            fw["q"],
            fw["qe"],
            fw["be"],
            fw["P"],
            fw["x"],
            fw["G"],
            fw["gain"],
            fw["innov"],
            fw["sinv"],
            fw["hvec"],
            qs,
            bs,
            ce,
            lam,
            Lam,
            carry,
        )
        if after_chunk is not None:
            after_chunk(lo, hi)
        if rec is not None:
            rec.release(lo, e_done)
        s_lo = min(lo * pr.epoch, n)
        if samples is not None:  # this call wrote the samples of its epochs and up to the next epoch
            samples.release(s_lo, max(s_done, min((hi - 1) * pr.epoch + pr.epoch, n)), ("q", "b"))
        e_done, s_done = hi, min((hi - 1) * pr.epoch + pr.epoch, n)
    return {"q": qs, "b": bs if with_bias else None, "cov_ep": ce}


def _filtered_cov(fw: dict[str, Any], out: np.ndarray | None = None) -> np.ndarray:
    """(E, 9) attitude block of the filtered covariance per epoch (forward filter output), made
    :data:`CHUNK_EPOCHS` epochs at a time (into ``out`` when given).
    """
    P = fw["P"]
    out = np.empty((len(P), 9)) if out is None else out
    rec = fw.get("records")
    for lo in range(0, len(P), CHUNK_EPOCHS):
        hi = min(len(P), lo + CHUNK_EPOCHS)
        out[lo:hi] = P[lo:hi, _ATT_FROM_PACKED]
        if rec is not None:
            rec.release(lo, hi, ("P",))
    return out
