"""The raw topics' Message records filled in one pass, in numba (the chunk writer's threads, GIL
released): the per-message header (sequence, log and publish time, the header stamp's seconds and
nanoseconds) and up to two float64 fields and one constant of each record, written with one store each
into the chunk's buffer, the bytes :func:`omotion.mcap.schemas.set_times` and the topics' numpy field
assignments write (tests/mcap/test_fill.py). A chunk of ``/imu/data_raw`` took ~10 numpy calls (each
a pass over the chunk and a take of the GIL); now it is one call (docs/decisions.md, "Ingest CPU and
memory").
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from ..conventions import NS_PER_S

__all__ = ["fill_records"]

#: Byte offsets of the Message record's per-message fields (:func:`omotion.mcap.schemas.record_dtype`)
_SEQ, _LOG, _PUB, _SEC, _NSEC = 11, 15, 23, 35, 39
_HEADER = {"seq": _SEQ, "log": _LOG, "pub": _PUB, "sec": _SEC, "nsec": _NSEC}


@intrinsic
def _store(typingctx, buf, at, value):  # noqa: ARG001 - numba's intrinsic signature
    """``buf[at : at + sizeof(value)] = value``'s little-endian bytes: one store of ``value``'s type at
    any byte offset (``align 1``: the record's fields are packed, not aligned).
    """

    def codegen(context, builder, signature, args):
        arr = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(arr.data, [args[1]])
        dst = builder.bitcast(ptr, context.get_value_type(signature.args[2]).as_pointer())
        builder.store(args[2], dst).align = 1
        return context.get_dummy_value()

    return types.void(buf, at, value), codegen


@njit(cache=True, nogil=True)
def _fill_kernel(buf, size, t, seq0, const_at, const, a_at, a, b_at, b):
    """Records ``buf`` (n · ``size`` bytes): times ``t`` (n,) int64, sequence from ``seq0``; the
    float64 ``const`` at ``const_at``; the rows of ``a`` (n, k) float64 at ``a_at``, of ``b`` at
    ``b_at`` (an offset < 0: none).
    """
    n = t.shape[0]
    ns = np.int64(NS_PER_S)
    for i in range(n):
        r = i * size
        ti = t[i]
        sec = ti // ns  # floor division, as np.divmod
        _store(buf, r + _SEQ, np.uint32((seq0 + i) & 0xFFFFFFFF))
        _store(buf, r + _LOG, ti)
        _store(buf, r + _PUB, ti)
        _store(buf, r + _SEC, np.int32(sec & 0xFFFFFFFF))
        _store(buf, r + _NSEC, np.uint32(ti - sec * ns))
        if const_at >= 0:
            _store(buf, r + const_at, const)
        if a_at >= 0:
            for j in range(a.shape[1]):
                _store(buf, r + a_at + 8 * j, a[i, j])
        if b_at >= 0:
            for j in range(b.shape[1]):
                _store(buf, r + b_at + 8 * j, b[i, j])


_NONE = np.zeros((0, 0), dtype=np.float64)


def _rows(values: np.ndarray | None) -> np.ndarray:
    if values is None:
        return _NONE
    v = np.ascontiguousarray(values, dtype=np.float64)
    return v.reshape(len(v), -1)


def fill_records(
    rec: np.ndarray,
    time_ns: np.ndarray,
    seq0: int,
    *,
    const: tuple[str, float] | None = None,
    a: tuple[str, np.ndarray] | None = None,
    b: tuple[str, np.ndarray] | None = None,
) -> None:
    """``set_times(rec, time_ns, seq0)``, then ``rec[name][:, 0] = value`` for ``const`` (the first
    element of a float64 array field, or the field itself) and ``rec[name] = values`` for ``a`` and
    ``b`` (float64 fields, (n, k) values), in one pass over the records ``rec`` (a contiguous array of
    a :func:`~omotion.mcap.schemas.record_dtype`).
    """
    fields = rec.dtype.fields or {}
    # the kernel's stores are unchecked: every one must fall inside its record
    if not rec.flags.c_contiguous or any(k not in fields or fields[k][1] != at for k, at in _HEADER.items()):
        raise ValueError(f"not contiguous Message records: {rec.dtype}")
    n, size = len(rec), rec.dtype.itemsize
    t = np.ascontiguousarray(time_ns, dtype=np.int64)
    rows = [_rows(None if x is None else x[1]) for x in (a, b)]
    at = [-1 if x is None else int(fields[x[0]][1]) for x in (const, a, b)]
    widths = [8 if const is not None else 0] + [8 * r.shape[1] for r in rows]
    if t.shape != (n,) or any(x is not None and len(r) != n for x, r in zip((a, b), rows, strict=True)):
        raise ValueError(f"{n} records, {len(t)} times and values of {[len(r) for r in rows]} rows")
    if any(o >= 0 and not (_NSEC + 4 <= o and o + w <= size) for o, w in zip(at, widths, strict=True)):
        raise ValueError(f"fields {at} of widths {widths} outside the payload of a {size}-byte record")
    _fill_kernel(
        rec.reshape(-1).view(np.uint8),
        size,
        t,
        np.int64(seq0),
        at[0],
        0.0 if const is None else float(const[1]),
        at[1],
        rows[0],
        at[2],
        rows[1],
    )
