"""The forward and backward passes of the smoother over the prepared inputs, and the records they keep.

:func:`_forward_arrays` runs :func:`~omotion.fusion._smoother_kernels.forward_kernel` and keeps, per
sample, the nominal quaternion (the buffer the backward pass then overwrites with the smoothed one)
and the flags, and per epoch the filtered state, covariance and the scalar updates the backward pass
reads; :func:`_backward_arrays` runs the adjoint (modified Bryson–Frazier) pass over them.
"""

from __future__ import annotations

import mmap
import tempfile
from dataclasses import dataclass

import numpy as np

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
    """

    q: np.ndarray | None
    b: np.ndarray | None
    cov_ep: np.ndarray
    flags: np.ndarray
    diag: np.ndarray | None
    nis: np.ndarray
    heading_correction_ep: np.ndarray | None = None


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
#: epochs are released from this process's memory (16 384 epochs: 27 min at 100 Hz, ~8 MB of records)
CHUNK_EPOCHS = 16384
#: the per-epoch records of one pass above this many bytes are kept in a memory-mapped temporary file
#: (64 MiB: passes of more than ~130 000 epochs, 3.6 h at 100 Hz with 0.1 s epochs)
SPILL_BYTES = 64 * 2**20
#: the folder of those files; None: :func:`tempfile.gettempdir` (``$TMPDIR``)
SPILL_DIR: str | None = None

_EPOCH_FIELDS = ("qe", "be", "P", "x", "G", "gain", "innov", "sinv", "hvec")


class _EpochRecords:
    """The per-epoch records of one pass (``qe``, ``be``, ``P``, ``x``, ``G``, ``gain``, ``innov``,
    ``sinv``, ``hvec``; see :func:`_forward_arrays`), in memory or, above :data:`SPILL_BYTES`, in a
    temporary file mapped into memory (``MAP_SHARED``, unlinked at creation: it disappears with its
    last array, even if the process is killed).

    Spilled records are file-backed pages: :meth:`release` drops those of a range of epochs from the
    process (``madvise(MADV_DONTNEED)``; the data stays in the file and the page cache, which the OS
    can write out and reclaim under memory pressure, unlike anonymous memory on a machine without
    swap) and the kernels fault them back in when they read them.
    """

    def __init__(self, n_ep: int, cov_dtype) -> None:
        f8 = np.dtype(np.float64)
        layout = {
            "qe": ((n_ep, 4), f8),
            "be": ((n_ep, 3), f8),
            "P": ((n_ep, 21), np.dtype(cov_dtype)),
            "x": ((n_ep, 6), f8),
            "G": ((n_ep, 9), f8),
            "gain": ((n_ep, 6, 6), np.dtype(_GAIN_DTYPE)),
            "innov": ((n_ep, 6), f8),
            "sinv": ((n_ep, 6), f8),
            "hvec": ((n_ep, 2), f8),
        }
        page = mmap.PAGESIZE
        self._rows: dict[str, tuple[int, int]] = {}  # name -> (byte offset, bytes per epoch)
        offset = 0
        for name, (shape, dt) in layout.items():
            row = int(np.prod(shape[1:])) * dt.itemsize
            self._rows[name] = (offset, row)
            offset += -(-(row * n_ep) // page) * page  # each array starts on a page
        self.nbytes = offset
        self._mm: mmap.mmap | None = None
        if offset <= SPILL_BYTES:
            self.arrays = {name: np.empty(shape, dtype=dt) for name, (shape, dt) in layout.items()}
            self.arrays["sinv"][:] = 0.0
            self.arrays["hvec"][:] = 0.0
            return
        with tempfile.TemporaryFile(dir=SPILL_DIR, prefix="omotion-smoother-") as f:
            f.truncate(offset)  # a sparse file: reads as zeros (sinv and hvec start at 0)
            self._mm = mmap.mmap(f.fileno(), offset)  # the mapping keeps its own descriptor
        self.arrays = {
            name: np.ndarray(shape, dtype=dt, buffer=self._mm, offset=self._rows[name][0])
            for name, (shape, dt) in layout.items()
        }

    @property
    def spilled(self) -> bool:
        """True when the records are in a memory-mapped file."""
        return self._mm is not None

    def release(self, e_lo: int, e_hi: int) -> None:
        """Drop the pages that hold only epochs ``e_lo .. e_hi - 1`` from this process (spilled only)."""
        if self._mm is None or not hasattr(mmap, "MADV_DONTNEED"):
            return
        page = mmap.PAGESIZE
        for offset, row in self._rows.values():
            a = offset + e_lo * row
            b = offset + e_hi * row
            a = -(-a // page) * page
            b = b // page * page
            if b > a:
                self._mm.madvise(mmap.MADV_DONTNEED, a, b - a)


def _forward_arrays(pr: Prepared, cov_dtype=np.float64, per_sample: bool = True) -> dict[str, np.ndarray]:
    """Run the forward kernel (epochs of ``pr.epoch`` samples, see :func:`K.forward_kernel`).

    Per sample: ``q`` (N, 4) nominal (filtered at epoch samples), ``b`` (N, 3), ``flags`` (N,),
    ``diag`` (N, 4). Per epoch: ``qe`` (E, 4), ``be`` (E, 3), ``P`` (E, 21) packed (see
    :func:`unpack_cov`) stored as ``cov_dtype`` (the kernel computes in float64 either way),
    ``x``, ``G``, and the update records the backward pass reads (an :class:`_EpochRecords`, in
    memory or spilled to a file, under ``records``). Without ``per_sample`` the per-sample ``b`` and
    ``diag`` are not computed (None). The kernel runs over :data:`CHUNK_EPOCHS` epochs at a time,
    the state handed from one call to the next (the same values as one call: tested).
    """
    n = len(pr.gyr)
    e = K.n_epochs(n, pr.epoch)
    q = np.empty((n, 4))
    b = np.empty((n if per_sample else 0, 3))
    fl = np.empty(n, dtype=np.int8)
    diag = np.empty((n if per_sample else 0, 4))
    rec = _EpochRecords(e, cov_dtype)
    ep = rec.arrays
    # the running state (the kernel overwrites it): copies, the Prepared record stays as it is
    q0 = np.array(pr.q0, dtype=float)
    b0 = np.array(pr.b0, dtype=float)
    P0 = np.array(pr.P0, dtype=float)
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
        rec.release(lo, hi)
    return {
        "q": q,
        "b": b if per_sample else None,
        "flags": fl,
        "diag": diag if per_sample else None,
        "records": rec,
        **ep,
    }


def _backward_arrays(
    pr: Prepared, fw: dict[str, np.ndarray], in_place: bool = False, with_bias: bool = True
) -> dict[str, np.ndarray]:
    """Run the backward kernel: per-sample smoothed ``q`` (N, 4), ``b`` (N, 3) (None without
    ``with_bias``), per-epoch ``cov_ep`` (E, 9) (per sample: :func:`sample_cov`).
    With ``in_place`` they overwrite the forward pass's per-sample ``fw["q"]``, ``fw["b"]`` (the
    kernel reads each nominal quaternion before it writes the smoothed one there; never the bias).
    Runs over :data:`CHUNK_EPOCHS` epochs at a time from the last, the adjoint handed over.
    """
    n = len(pr.gyr)
    qs = fw["q"] if in_place else np.empty((n, 4))
    bs = (fw["b"] if in_place else np.empty((n, 3))) if with_bias else np.empty((0, 3))
    e = len(fw["qe"])
    ce = np.empty((e, 9))
    lam, Lam, carry = np.zeros(6), np.zeros((6, 6)), np.zeros(6)
    rec = fw.get("records")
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
        if rec is not None:
            rec.release(lo, hi)
    return {"q": qs, "b": bs if with_bias else None, "cov_ep": ce}


def _filtered_cov(fw: dict[str, np.ndarray]) -> np.ndarray:
    """(E, 9) attitude block of the filtered covariance per epoch (forward filter output)."""
    return np.ascontiguousarray(fw["P"][:, _ATT_FROM_PACKED], dtype=float)
