"""InputError, the one exception for bad user input, and the checks of a single value that
raise it naming the file, the line and the field (or the flag)."""

from __future__ import annotations

import math
import os


class InputError(ValueError):
    """Bad user input (a file, a field, a flag). The CLI prints it and exits with code 2."""

    def __init__(self, message: str, path: str | os.PathLike | None = None,
                 field: str | None = None, line: int | None = None):
        self.path, self.field, self.line, self.message = path, field, line, message
        where = ""
        if path is not None:
            where = f"{path}"
            if line is not None:
                where += f", line {line}"
            if field is not None:
                where += f", field '{field}'"
            where += ": "
        elif field is not None:
            where = f"field '{field}': "
        super().__init__(where + message)


def shown(value, n: int = 60) -> str:
    """``repr(value)`` cut to ``n`` characters, for a message that quotes user input."""
    r = repr(value)
    return r if len(r) <= n else r[: n - 15] + " ... " + r[-10:]


def finite_number(value, path, field) -> float:
    """``value`` as a finite float; a bool, a string, an overflowing integer, NaN or inf
    raise :class:`InputError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"expected a number, got {shown(value)}", path, field)
    try:
        v = float(value)
    except OverflowError:
        raise InputError("the integer overflows a float64", path, field) from None
    if not math.isfinite(v):
        raise InputError(f"value {v!r} is not finite", path, field)
    return v


def check_in_range(v: float, path, field, lo, hi, reason):
    """Raise :class:`InputError` unless ``lo <= v <= hi`` (``reason``: whose limit it is)."""
    if not lo <= v <= hi:
        raise InputError(f"{v!r} is outside {lo:g} .. {hi:g}: the limit for {reason}", path,
                         field)
