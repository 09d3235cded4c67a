"""The CSV log format: reading, unit conversion and validation.

One file per run::

    # payload_kg: 10            <- metadata: '# key: value' lines before the header
    # synthetic: true
    t[s],x[mm],p1[bar],p2[bar],u[V]
    0.000,50.0123,15.012,28.443,0.01234
    ...

Required columns: ``t`` (s), ``x`` (m, cylinder displacement), ``p1``, ``p2`` (Pa, cap and rod
side) and ``u`` (V, valve command, held from this row's time to the next one's). Optional:
``v`` (m/s), ``ps``, ``pr`` (Pa, supply and return). A unit in brackets after the name is
converted to SI; other columns are ignored. ``#`` lines are comments anywhere.

Every problem is an :class:`~hydroarc_jax.io.InputError` naming the file, the line and the
column, raised before anything is computed, so a bad file in a batch stops the whole batch
and nothing is written.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydroarc_jax.io import InputError
from hydroarc_jax.params import PlantParams

REQUIRED = ("t", "x", "p1", "p2", "u")
OPTIONAL = ("v", "ps", "pr")
KNOWN = REQUIRED + OPTIONAL

_PRESSURE_UNITS = {"pa": 1.0, "kpa": 1e3, "bar": 1e5, "mpa": 1e6, "psi": 6894.757293168361}
#: Accepted units per column (lower case) and their factor to SI.
UNITS = {
    "t": {"s": 1.0, "ms": 1e-3},
    "x": {"m": 1.0, "mm": 1e-3},
    "v": {"m/s": 1.0, "mm/s": 1e-3},
    "u": {"v": 1.0},
    "p1": _PRESSURE_UNITS, "p2": _PRESSURE_UNITS, "ps": _PRESSURE_UNITS, "pr": _PRESSURE_UNITS,
}
#: How each column is written by :func:`write_log` (unit, decimals).
WRITE_FORMAT = {"t": ("s", 4), "x": ("mm", 4), "v": ("mm/s", 3), "p1": ("bar", 4),
                "p2": ("bar", 4), "ps": ("bar", 4), "pr": ("bar", 4), "u": ("V", 5)}

_HEADER_CELL = re.compile(r"^\s*([^\[\]]*?)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")


@dataclass(frozen=True)
class LoadOptions:
    """Validation settings of :func:`load_log`.

    min_samples: fewer rows than this is an error.
    dt_tolerance: a sample interval deviating from the median by more than this fraction is
        irregular sampling (an error naming the line).
    p_min: a pressure below this (Pa) is "far below 0" (noise around a cavitating chamber can
        dip a few 1e4 Pa below 0, so the default leaves room for it).
    p_max_factor: a pressure above this times the supply is out of range (a single-rod
        cylinder can intensify the rod side above supply when decelerating, so not 1.0).
    x_margin: position tolerance beyond [0, stroke], m.
    """

    min_samples: int = 100
    dt_tolerance: float = 0.05
    p_min: float = -5e5
    p_max_factor: float = 1.5
    x_margin: float = 0.005


@dataclass
class Log:
    """One run, in SI units. ``u[k]`` is the command held over [t[k], t[k+1])."""

    path: str
    t: np.ndarray
    x: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    u: np.ndarray
    v: np.ndarray | None = None
    ps: np.ndarray | None = None
    pr: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)
    #: File line number of each data row (for error messages about a sample).
    lines: np.ndarray | None = None

    @property
    def name(self) -> str:
        return Path(self.path).stem

    @property
    def Ts(self) -> float:
        return float(np.median(np.diff(self.t)))

    def __len__(self) -> int:
        return self.t.shape[0]

    def context(self, params: PlantParams) -> dict:
        """payload, supply and return pressure of this run: metadata / columns, else params."""
        ctx = {"payload_kg": float(params.payload_kg), "Ps": float(params.Ps), "Pr": float(params.Pr)}
        if "payload_kg" in self.metadata:
            ctx["payload_kg"] = self.metadata["payload_kg"]
        if self.ps is not None:
            ctx["Ps"] = float(np.mean(self.ps))
        if self.pr is not None:
            ctx["Pr"] = float(np.mean(self.pr))
        return ctx


def parse_column_map(text: str | None) -> dict:
    """``'time=t,pos=x'`` -> {'time': 't', 'pos': 'x'} (file name -> canonical name)."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise InputError(f"--columns entry {item!r} is not NAME=COLUMN", field="columns")
        src, dst = (s.strip() for s in item.split("=", 1))
        if dst not in KNOWN:
            raise InputError(f"--columns maps {src!r} to unknown column {dst!r}; valid: "
                             f"{', '.join(KNOWN)}", field="columns")
        out[src] = dst
    return out


def _metadata_value(text: str):
    text = text.strip()
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return float(text)
    except ValueError:
        return text


def _parse_header(cells, path, line, column_map):
    """Map header cells to (canonical name, SI factor) per column index."""
    cols = {}
    for j, raw in enumerate(cells):
        m = _HEADER_CELL.match(raw)
        if not m or not m.group(1):
            raise InputError(f"cannot read column name {raw!r}", path, field=f"column {j + 1}", line=line)
        name, unit = m.group(1), m.group(2)
        canon = column_map.get(name, name)
        if canon not in KNOWN:
            continue  # extra columns (a trigger, a temperature ...) are ignored
        if canon in cols:
            raise InputError(f"column {canon!r} appears twice", path, field=raw, line=line)
        factor = 1.0
        if unit is not None:
            units = UNITS[canon]
            if unit.lower() not in units:
                raise InputError(f"unknown unit {unit!r} for column {canon!r}; valid: "
                                 f"{', '.join(sorted(units))}", path, field=raw, line=line)
            factor = units[unit.lower()]
        cols[canon] = (j, factor, raw)
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        found = ", ".join(c.strip() for c in cells)
        raise InputError(f"missing required column(s) {missing} (header has: {found}); map other "
                         f"names with --columns NAME={missing[0]}", path, field=missing[0], line=line)
    return cols


def load_log(path, params: PlantParams | None = None, column_map: dict | None = None,
             options: LoadOptions = LoadOptions()) -> Log:
    """Read and validate one CSV log (see the module docstring for the format).

    ``params`` gives the supply pressure and stroke for the range checks (defaults: the
    bundled plant). Raises :class:`InputError` naming file, line and column on any problem.
    """
    params = params if params is not None else PlantParams()
    column_map = column_map or {}
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError("file not found", path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read: {e}", path) from None
    if not text.strip():
        raise InputError("empty file", path, line=1)

    metadata: dict = {}
    header = None
    rows, lines = [], []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or all(not c.strip() for c in row):
            continue
        first = row[0].lstrip()
        if first.startswith("#"):
            if header is None:
                body = ",".join(row).lstrip()[1:]
                if ":" in body:
                    key, value = body.split(":", 1)
                    if key.strip():
                        metadata[key.strip()] = _metadata_value(value)
            continue
        if header is None:
            header = _parse_header(row, path, lineno, column_map)
            header_line = lineno
            ncells = len(row)
            continue
        if len(row) != ncells:
            raise InputError(f"expected {ncells} cells, found {len(row)}", path, line=lineno)
        rows.append(row)
        lines.append(lineno)
    if header is None:
        raise InputError("no header row (only comments)", path, line=1)
    if not rows:
        raise InputError("no data rows after the header", path, line=header_line)
    if len(rows) < options.min_samples:
        raise InputError(f"too few samples: {len(rows)} (at least {options.min_samples} needed)",
                         path, line=lines[-1])

    data = {}
    for canon, (j, factor, raw) in header.items():
        col = np.empty(len(rows))
        for i, row in enumerate(rows):
            cell = row[j].strip()
            try:
                val = float(cell)
            except ValueError:
                raise InputError(f"not a number: {cell!r}", path, field=raw, line=lines[i]) from None
            if not math.isfinite(val):
                raise InputError(f"{cell!r} is not a finite number (NaN or inf)", path,
                                 field=raw, line=lines[i])
            col[i] = val * factor
        data[canon] = col
    lines = np.asarray(lines)
    if "payload_kg" in metadata:
        pl = metadata["payload_kg"]
        if not isinstance(pl, float) or not math.isfinite(pl) or pl < 0:
            raise InputError(f"metadata payload_kg must be a number >= 0, got {pl!r}", path,
                             field="payload_kg")

    log = Log(path=str(path), metadata=metadata, lines=lines, **data)
    _check_values(log, header, params, options)
    return log


def _check_values(log: Log, header, params: PlantParams, opt: LoadOptions):
    path, lines = log.path, log.lines
    raw = {c: header[c][2] for c in header}
    dt = np.diff(log.t)
    bad = np.nonzero(dt <= 0)[0]
    if bad.size:
        i = bad[0] + 1
        raise InputError(f"time does not increase: t = {log.t[i]!r} s after {log.t[i - 1]!r} s",
                         path, field=raw["t"], line=int(lines[i]))
    med = float(np.median(dt))
    off = np.nonzero(np.abs(dt - med) > opt.dt_tolerance * med)[0]
    if off.size:
        i = off[0] + 1
        raise InputError(
            f"irregular sampling: interval {dt[i - 1] * 1e3:.4g} ms before this row, the median is "
            f"{med * 1e3:.4g} ms (tolerance {opt.dt_tolerance:.0%}); {off.size} such interval(s), "
            "resample the log to a fixed rate", path, field=raw["t"], line=int(lines[i]))
    Ps = float(np.mean(log.ps)) if log.ps is not None else float(params.Ps)
    for name in ("p1", "p2", "ps", "pr"):
        p = getattr(log, name)
        if p is None:
            continue
        i_lo, i_hi = int(np.argmin(p)), int(np.argmax(p))
        if p[i_lo] < opt.p_min:
            raise InputError(f"pressure {p[i_lo]:.4g} Pa is far below 0 (limit {opt.p_min:.3g} Pa): "
                             "check the sensor offset and the unit", path, field=raw[name],
                             line=int(lines[i_lo]))
        if p[i_hi] > opt.p_max_factor * Ps:
            raise InputError(f"pressure {p[i_hi]:.4g} Pa is above {opt.p_max_factor} x supply "
                             f"({Ps:.4g} Pa): check the unit", path, field=raw[name],
                             line=int(lines[i_hi]))
    lo, hi = -opt.x_margin, params.stroke + opt.x_margin
    i_lo, i_hi = int(np.argmin(log.x)), int(np.argmax(log.x))
    if log.x[i_lo] < lo or log.x[i_hi] > hi:
        i = i_lo if log.x[i_lo] < lo else i_hi
        raise InputError(f"position {log.x[i]:.5g} m is outside the stroke [0, {params.stroke:g}] m "
                         f"(+-{opt.x_margin:g} m): check the unit and the zero", path,
                         field=raw["x"], line=int(lines[i]))
    if np.max(np.abs(log.u)) > 1.5 * params.u_max:
        i = int(np.argmax(np.abs(log.u)))
        raise InputError(f"valve command {log.u[i]:.4g} V is beyond 1.5 x the valve limit "
                         f"{params.u_max:g} V: check the unit", path, field=raw["u"], line=int(lines[i]))


def load_logs(paths, params: PlantParams | None = None, column_map: dict | None = None,
              options: LoadOptions = LoadOptions()) -> list[Log]:
    """Load and validate every file; the first bad one raises (nothing is computed)."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("no log files given", field="LOGS")
    expanded = []
    for p in paths:
        if p.is_dir():
            found = sorted(p.glob("*.csv"))
            if not found:
                raise InputError("folder holds no *.csv logs", p)
            expanded.extend(found)
        else:
            expanded.append(p)
    logs = [load_log(p, params, column_map, options) for p in expanded]
    rates = {round(lg.Ts, 9) for lg in logs}
    if len(rates) > 1:
        raise InputError(f"logs have different sample intervals {sorted(rates)} s; resample them "
                         "to one rate", logs[0].path)
    return logs


def log_to_csv(log: Log, metadata: dict | None = None, columns=("t", "x", "p1", "p2", "u")) -> str:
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
