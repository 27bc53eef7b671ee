"""The raw reader's own parser of a block of data rows (the fast path), in numba: bytes to float64.

:func:`parse_numbers` reads a block of lines of ``ncols`` delimited fields and gives the (N, ncols)
float64 table that ``pandas.read_csv(engine="c", dtype=float64)`` gives for the same text, bit for
bit, or None ("declined") for any text outside the small language below; the caller then asks pandas
(:func:`omotion.ingest.raw_parse._parse_pandas`), which accepts or refuses the block as before. So a
declined block costs one pandas parse, as every block did, and an accepted one never imports pandas.

The language accepted (anything else is declined):

- lines end with LF or CRLF; the last line may have no end; no other CR, no blank line, no line
  with more or fewer than ``ncols`` fields (pandas would pad or refuse it);
- a field is spaces, an optional number, spaces; an empty field (nothing between the delimiters) is
  NaN (``na_values=[""]``); a field of spaces only is declined;
- a number is ``[+-]? (digits [D digits*]? | D digits+) ([eE] [+-]? digits+)?`` with D the decimal
  separator (``.``, or ``,`` with ``decimal_comma``), at most 9 exponent digits;
- its value is decided only where one IEEE operation gives the correctly rounded double (Clinger's
  fast path): the digits, leading zeros skipped, make an integer M ≤ 2⁵³ (exact as a double) and the
  power of ten E (the exponent less the fraction digits) is within ±22 (10^|E| exact); the value is
  M · 10^E or M / 10^-E, one correctly rounded multiplication or division, negated for ``-`` (so
  ``-0`` is −0.0); M = 0 gives ±0.0 for any E. Any other number (more significant digits, larger
  exponents, subnormals) is declined.

Why that equals pandas: pandas ≥ 3 parses a number with fast_float (correctly rounded, so equal to
any correctly rounded parse), pandas 2 with ``precise_xstrtod``, which accumulates the digits exactly
below 2⁵³ and applies the same one multiplication or division by an exact power of ten within ±22.
In the accepted language both are the correctly rounded double, which is what this computes. The
tests hold it to the installed pandas bit for bit (``view(np.uint64)``), on every export the tests
and the simulator write and on generated hostile numbers (tests/ingest/test_raw_numbers.py).

Every kernel releases the GIL (``nogil``) and is compiled once into numba's cache (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: 10**0 .. 10**22: every one exact as a double (5**22 < 2**53)
_POW10 = np.array([10.0**k for k in range(23)], dtype=np.float64)
_TWO53 = 1 << 53
_NL, _CR, _SP = 10, 13, 32
_PLUS, _MINUS, _ZERO, _NINE = 43, 45, 48, 57
_E_LOWER, _E_UPPER = 101, 69
#: most exponent digits read (more is declined: no overflow of the exponent's integer)
_MAX_EXP_DIGITS = 9


@njit(cache=True, nogil=True)
def _count_rows(buf):
    """Lines of ``buf`` (newlines, plus one for a last line without one)."""
    n = buf.shape[0]
    rows = 0
    for i in range(n):
        if buf[i] == 10:
            rows += 1
    if n and buf[n - 1] != 10:
        rows += 1
    return rows


@njit(cache=True, nogil=True)
def _parse_kernel(buf, ncols, delim, dec, out):
    """Parse ``buf`` into ``out`` (ncols, rows): the rows parsed, or -1 when the text is declined.

    ``buf`` ends with a newline (the caller appends one when the block does not): every loop within a
    line stops at that newline at the latest, so only the line loop checks the end.
    """
    n = buf.shape[0]
    pow10 = _POW10
    i = 0
    row = 0
    rows = out.shape[1]
    while i < n:
        if row >= rows:
            return -1
        for j in range(ncols):
            start = i
            while buf[i] == _SP:
                i += 1
            spaces = i > start
            c = buf[i]
            neg = c == _MINUS
            signed = neg or c == _PLUS
            if signed:
                i += 1
            m = 0
            digits = 0
            while True:
                d = np.int64(buf[i]) - _ZERO
                if d < 0 or d > 9:
                    break
                m = m * 10 + d
                digits += 1
                i += 1
            e10 = 0
            point = buf[i] == dec
            if point:
                i += 1
                first = i
                while True:
                    d = np.int64(buf[i]) - _ZERO
                    if d < 0 or d > 9:
                        break
                    m = m * 10 + d
                    i += 1
                e10 = first - i
                digits += i - first
            if digits == 0:
                if signed or point or spaces:
                    return -1  # "-", ".", "+." or a field of spaces: pandas decides
                value = np.nan
            else:
                if digits > 15 and _too_big(buf, i - digits - point, i):
                    return -1  # more than 2**53 in the digits: not one exact operation
                c = buf[i]
                if c == _E_LOWER or c == _E_UPPER:
                    i += 1
                    c = buf[i]
                    eneg = c == _MINUS
                    if eneg or c == _PLUS:
                        i += 1
                    ex = 0
                    first = i
                    while True:
                        d = np.int64(buf[i]) - _ZERO
                        if d < 0 or d > 9:
                            break
                        ex = ex * 10 + d
                        i += 1
                        if i - first > _MAX_EXP_DIGITS:
                            return -1
                    if i == first:
                        return -1  # "1e", "1e+": pandas refuses the field
                    e10 += -ex if eneg else ex
                if m == 0:
                    value = 0.0
                elif e10 < 0:
                    if e10 < -22:
                        return -1
                    value = np.float64(m) / pow10[-e10]
                else:
                    if e10 > 22:
                        return -1
                    value = np.float64(m) * pow10[e10]
                if neg:
                    value = -value
                while buf[i] == _SP:
                    i += 1
            out[j, row] = value
            if j < ncols - 1:
                if buf[i] != delim:
                    return -1  # too few fields, or a character that is not part of a number
                i += 1
        # the end of the line: LF or CRLF
        c = buf[i]
        if c == _NL:
            i += 1
        elif c == _CR and buf[i + 1] == _NL:
            i += 2
        else:
            return -1  # too many fields, a lone CR, or a character that is not part of a number
        row += 1
    return row


@njit(cache=True, nogil=True)
def _too_big(buf, lo, hi):
    """Whether the digits of ``buf[lo:hi]`` (a decimal separator among them skipped), leading zeros
    left out, make an integer above 2**53 (then the accumulation in int64 may have wrapped, too).
    """
    m = 0
    for k in range(lo, hi):
        d = np.int64(buf[k]) - _ZERO
        if 0 <= d <= 9:
            m = m * 10 + d
            if m > _TWO53:
                return True
    return False


def parse_numbers(body: bytes | memoryview, ncols: int, delim: str, decimal_comma: bool) -> np.ndarray | None:
    """The block's (N, ncols) float64 table, one row per line (NaN for empty fields), or None when the
    text is outside this parser's language (module docstring): pandas then decides.

    ``body`` is whole lines (the last one may have no newline); ``delim`` one character (``,`` ``;``
    or tab). The table is column-major, as pandas' ``to_numpy`` gives it.
    """
    buf = np.frombuffer(body, dtype=np.uint8)
    if not len(buf) or len(delim) != 1 or buf[-1] == _CR:
        return None
    if buf[-1] != _NL:  # the last block of a file without a newline at its end: one copy, with one
        buf = np.concatenate([buf, np.array([_NL], dtype=np.uint8)])
    out = np.empty((ncols, _count_rows(buf)), dtype=np.float64)
    got = _parse_kernel(buf, ncols, ord(delim), ord("," if decimal_comma else "."), out)
    if got < 0 or got != out.shape[1]:
        return None
    return out.T
