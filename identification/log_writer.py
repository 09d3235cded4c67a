"""Writing a log in the bundled CSV format (what ``hydroarc synth-logs`` writes)."""

from __future__ import annotations

import numpy as np

from .log_format import UNITS

#: How each column is written by :func:`write_log` (unit, decimals).
WRITE_FORMAT = {"t": ("s", 4), "x": ("mm", 4), "v": ("mm/s", 3), "p1": ("bar", 4),
                "p2": ("bar", 4), "ps": ("bar", 4), "pr": ("bar", 4), "u": ("V", 5),
                "xd": ("mm", 4)}


def log_to_csv(log, metadata: dict | None = None, columns=("t", "x", "p1", "p2", "u")) -> str:
    """The CSV text of a log in the bundled format (units in the header, metadata first)."""
    meta = {**(metadata or {}), **log.metadata}  # extra keys first, the log's own win
    out = [f"# {k}: {v}" for k, v in meta.items()]
    header, cols = [], []
    for c in columns:
        unit, dec = WRITE_FORMAT[c]
        header.append(f"{c}[{unit}]")
        cols.append((np.asarray(getattr(log, c)) / UNITS[c][unit.lower()], dec))
    out.append(",".join(header))
    fmts = [f"{{:.{dec}f}}" for _, dec in cols]
    arrays = [a for a, _ in cols]
    for i in range(len(log.t)):
        out.append(",".join(f.format(a[i]) for f, a in zip(fmts, arrays)))
    return "\n".join(out) + "\n"
