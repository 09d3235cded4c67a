"""Vectorised parsing of a block of numeric CSV lines: numpy on the whole block, no loop per cell.

:func:`parse_fast` handles the form loggers write almost always: decimal numbers
``-?digits[.digits]`` (at most 8 digits before and 8 after the point), one delimiter, ``\\n``
line ends. One pass over the bytes finds every delimiter, newline and decimal point; then,
per token, the 8 bytes before its end are loaded as one 64-bit word, the bytes that are not
its digits are masked off, the digits below the point move up one byte to close the gap, a
check in the word makes sure every remaining byte is a digit, and three multiply-shift-mask
steps (SWAR) turn the 8 digits into an integer. A token of 8 digits and a point takes its
ninth character with one byte gather; a column with longer tokens (a time of 12345.6789 s, a
pressure in Pa) takes its int digits from a second word, per column. The value is
``mantissa / 10**k`` with the mantissa exact and below 2**53: one correctly rounded division,
the same double as ``float(text)`` / strtod, bit for bit (checked against ``float`` with
hypothesis in the tests).

Anything else in the block (an exponent, a ``+``, blanks, quotes, text, NaN, a comment, a
ragged row, more digits) makes it return None; the caller then cleans the block (comments,
blank lines, CRs, quotes) or parses it with ``np.loadtxt``, and, if that fails too, finds the
offending line and cell with a plain Python loop for the message.

Cost on a 1 M-row log of the bundled format: about 4 ns per byte, against about 6 for
``np.loadtxt`` (one core of a shared 2-vCPU VM; see benchmarks/identify_loader.py). Every
array operation releases the GIL, so blocks parse in parallel on a thread pool.
"""

from __future__ import annotations

import numpy as np

#: Bytes read before the first byte of a block (the first token's words start before it).
PAD = 8

_U = np.uint64
_ZEROS = _U(0x3030303030303030)  # eight ASCII '0'
_K76 = _U(0x7676767676767676)  # + this sets the high bit of a byte above 9
_HIGH = _U(0x8080808080808080)
_M1, _M2, _M3 = _U(0x00FF00FF00FF00FF), _U(0x0000FFFF0000FFFF), _U(0x00000000FFFFFFFF)
_S8, _S16, _S32 = _U(8), _U(16), _U(32)
_T10, _T100, _T10K = _U(10), _U(100), _U(10000)
# A word holds the 8 bytes before a position, the last one in the high byte: the token's last
# k characters are its top k bytes.
_TOP = np.array([0] + [((1 << (8 * k)) - 1) << (8 * (8 - k)) for k in range(1, 9)], dtype=np.uint64)
_POW10_INT = np.array([10 ** k for k in range(9)], dtype=np.uint64)
# Divisors 10**k, then -10**k: a negative token divides by the negative power (IEEE division is
# sign-symmetric, so this is exactly -(m / 10**k), and "-0.0" gives -0.0 as float() does).
_POW10_SIGNED = np.array([10.0 ** k for k in range(9)] + [-(10.0 ** k) for k in range(9)])
_EXACT = 2 ** 53  # integers below this are exact doubles


def padded(block: bytes) -> np.ndarray:
    """The block as uint8 with PAD bytes of ``'\\n'`` before it and after it."""
    buf = np.empty(len(block) + 2 * PAD, np.uint8)
    buf[:PAD] = 10
    buf[PAD + len(block):] = 10
    buf[PAD:PAD + len(block)] = np.frombuffer(block, np.uint8)
    return buf


def _digits(d):
    """Eight digit values per word (0-9 per byte, the first digit in the low byte) -> the
    integer they write, in place."""
    t = d >> _S8
    d *= _T10
    d += t
    d &= _M1
    t = d >> _S16
    d *= _T100
    d += t
    d &= _M2
    t = d >> _S32
    d *= _T10K
    d += t
    d &= _M3
    return d


def _not_digits(d) -> bool:
    """Whether any byte of any word is above 9 (a character that is not a digit)."""
    return bool((np.bitwise_or.reduce(d + _K76) | np.bitwise_or.reduce(d)) & _HIGH)


def parse_fast(buf: np.ndarray, n: int, delim: int, ncols: int) -> np.ndarray | None:
    """Parse ``buf[PAD:PAD + n]`` (whole lines, each ending in ``\\n``; see :func:`padded`)
    into an (rows, ncols) float64 array, or None if the block is not in the simple form."""
    if n == 0:
        return np.empty((0, ncols))
    a = buf[PAD:PAD + n]
    if a[-1] != 10:
        return None
    sep = a == delim
    nl = a == 10
    nrows = int(np.count_nonzero(nl))
    sep |= nl
    del nl
    nsep = int(np.count_nonzero(sep))
    if nsep != nrows * ncols or nsep == 0:
        return None
    dot = a == 46
    ndot = int(np.count_nonzero(dot))
    sep |= dot
    marks = np.flatnonzero(sep)  # every delimiter, newline and point, in order
    del sep, dot
    if ndot == nsep:
        # Every token has one point (the usual "%.4f" log): marks alternate point, end.
        point, end = marks[0::2], marks[1::2]
        if not np.all(a.take(point) == 46):
            return None
        has_point = True
    else:
        kind = a[marks] == 46
        ends = np.flatnonzero(~kind)
        if np.any(kind[1:] & kind[:-1]):
            return None  # two points in one token
        end = marks[ends]
        before = ends - 1
        has_point = np.zeros(end.size, bool)
        ok = before >= 0
        has_point[ok] = kind[before[ok]]
        point = np.where(has_point, marks[np.maximum(before, 0)], end)
    if not np.all(a.take(end[ncols - 1::ncols]) == 10):
        return None  # rows: the last token of each ends at a newline (as many as rows)
    start = np.empty_like(end)
    start[0] = 0
    np.add(end[:-1], 1, out=start[1:])
    neg = a.take(start) == 45
    n_int = point - start
    n_int -= neg
    n_frac = end - point
    n_frac -= has_point
    n_dig = n_int + n_frac
    if n_dig.min() < 1 or n_int.max() > 8 or n_frac.max() > 8:
        return None
    # (Table look-ups below use take(mode="wrap"): the indices are in range, checked above,
    # and take skips the bounds check of fancy indexing, 3x faster on these sizes.)
    # 8 bytes ending just before position p of the block: buf[PAD + p - 8 : PAD + p].
    words = np.ndarray((buf.size - 7,), dtype="<u8", buffer=buf, offset=0, strides=(1,))
    w = words.take(end + (PAD - 8))
    w ^= _ZEROS  # digits -> 0..9; every other byte -> above 9
    # Tokens whose digits and point fit in the one word: the frac digits are its top n_frac
    # bytes, the int digits below the point move up one byte to close the gap.
    low = _TOP.take(n_frac, mode="wrap")
    if has_point is True:
        shifted = w << _S8
    else:
        shifted = np.where(has_point, w << _S8, w)
    shifted &= _TOP.take(n_dig, mode="clip") ^ low
    d = w & low
    d |= shifted
    del shifted
    n_chars = n_dig + has_point  # digits and the point
    long_cols = []
    if n_chars.max() > 8:
        # Eight digits and a point (t = 1234.5678): the shift freed the low byte for the
        # ninth character from the end, one byte gather.
        nine = n_chars == 9
        nine &= n_frac < 8  # (with 8 frac digits the ninth character is the point)
        if nine.any():
            x9 = buf.take(end + (PAD - 9))  # bytes: the mask and the digit check stay uint8
            x9 ^= np.uint8(0x30)
            x9 *= nine
            d |= x9
        # Columns with still longer tokens (a pressure in Pa, 12345.6789): the int digits come
        # from a second word, the one before the point; per column (strided views, no fancy
        # indexing), for every token of that column.
        long_cols = [j for j in range(ncols) if n_chars[j::ncols].max() > 9]
    d2 = d.reshape(nrows, ncols)
    m_long = []
    for j in long_cols:
        col = np.s_[j::ncols]
        wi = words[point[col] + (PAD - 8)]  # (take copies all of `words` first: slower here)
        wi ^= _ZEROS
        wi &= _TOP.take(n_int[col], mode="wrap")
        df = w[col] & low[col]
        if _not_digits(wi) or _not_digits(df):
            return None
        m = _digits(wi)
        m *= _POW10_INT.take(n_frac[col], mode="wrap")
        m += _digits(df)
        if m.max() >= _EXACT:
            return None
        d2[:, j] = 0
        m_long.append((j, m))
    if _not_digits(d):
        return None
    mant = _digits(d)
    mant2 = mant.reshape(nrows, ncols)
    for j, m in m_long:
        mant2[:, j] = m
    val = mant.astype(np.float64)
    n_frac += neg * 9
    val /= _POW10_SIGNED.take(n_frac, mode="wrap")
    return val.reshape(nrows, ncols)
