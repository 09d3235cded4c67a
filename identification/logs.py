"""Logs of test runs: what a log is (:class:`Log`, SI arrays), how one is loaded
(:func:`load_log`, :func:`load_logs`) and the loader's settings (:class:`LoadOptions`).

One file per run::

    # payload_kg: 10            <- metadata: '# key: value' lines before the header
    # synthetic: true
    t[s],x[mm],p1[bar],p2[bar],u[V]
    0.000,50.0123,15.012,28.443,0.01234
    ...

Required columns: ``t`` (s), ``x`` (m, cylinder displacement), ``p1``, ``p2`` (Pa, cap and rod
side) and ``u`` (V, valve command, held from this row's time to the next one's). Optional:
``v`` (m/s), ``ps``, ``pr`` (Pa, supply and return), ``xd`` (m, the desired position of a
closed-loop run, for replay). A unit in brackets after the name is
converted to SI; other columns are ignored. ``#`` lines are comments anywhere.

What real loggers write is read too (docs/log_formats.md): ``,``, ``;`` or tab as the
delimiter (detected), decimal commas, a units row under the header, units in the column map
(``pos_mm=x[mm]``), a UTF-8 byte order mark, quoted fields, ``\r\n`` line ends, comment
lines of any length, gzip-compressed files, Parquet, ISO-8601 or epoch time stamps (time from
the first sample), the command in ``%`` of u_max or in ``mA`` (with a stated full scale),
and logs with jitter or short gaps (``LoadOptions(resample=...)``).

Every problem is an :class:`~hydroarc_jax.errors.InputError` naming the file, the line and the
column, raised before anything is computed, so a bad file in a batch stops the whole batch
and nothing is written; the checks (:mod:`.log_checks`) include the unit slips that would
otherwise come back as a confident fit. The text is parsed by pandas (:mod:`.log_reader`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydroarc_jax.errors import InputError
from hydroarc_jax.params import PlantParams

from . import units as U
from .log_checks import (
    PAYLOAD_MAX_KG,
    SUPPLY_MAX_PA,
    SUPPLY_MIN_PA,
    check_metadata,
    check_values,
)
from .log_format import KNOWN, OPTIONAL, REQUIRED, UNITS, Column, parse_column_map
from .log_reader import read_table
from .log_writer import WRITE_FORMAT, log_to_csv

__all__ = ["Log", "LoadOptions", "load_log", "load_logs", "parse_column_map", "log_to_csv",
           "resample", "REQUIRED", "OPTIONAL", "KNOWN", "UNITS", "WRITE_FORMAT"]

#: A time column whose first value is above this (s, 1973) holds epoch time stamps: the log's
#: time is taken from its first sample (no test run lasts three years).
EPOCH_MIN_S = 1e8
#: Largest gap between samples that ``resample`` bridges by default (s): ten control periods
#: of 1 ms. A servovalve (10 Hz) moves the rod a good deal within 100 ms, so interpolating
#: across more than this would invent the motion.
MAX_GAP_S = 0.01


@dataclass(frozen=True)
class LoadOptions:
    """Settings of :func:`load_log`.

    min_samples: fewer rows than this is an error.
    dt_tolerance: a sample interval deviating from the median by more than this fraction is
        irregular sampling (an error naming the line; ``resample`` fixes it).
    p_min: a pressure below this (Pa) is "far below 0" (noise around a cavitating chamber can
        dip a few 1e4 Pa below 0, so the default leaves room for it).
    p_max_factor: a pressure above this times the supply is out of range (a single-rod
        cylinder can intensify the rod side above supply when decelerating, so not 1.0).
    x_margin: position tolerance beyond [0, stroke], m.
    delimiter: ``','``, ``';'``, ``'\\t'`` (or another single character, ``'|'``); None:
        detected from the header and the first data row.
    decimal: ``'.'`` or ``','``; None: a comma when the delimiter is not one and the data
        has commas and no points.
    plausibility: the unit-slip checks (sample interval, pressure peak, position range,
        metadata ranges); turn off only for a rig outside the bounds of :mod:`.log_checks`.
    payload_max_kg, supply_range_pa: the metadata bounds (see PAYLOAD_MAX_KG, SUPPLY_*_PA).
    resample: a period (s, e.g. the control period 1e-3): the log is resampled onto
        t0, t0 + period, ... before the checks: x, p1, p2, v, ps, pr linearly interpolated,
        the command u held (zero-order, as the valve saw it). None: no resampling.
    max_gap_s: with ``resample``, a gap between two samples longer than this is refused
        (an error naming the line): interpolation across it would invent the motion.
    u_full_scale_ma: for a command logged in mA, the current that means u_max (a servovalve's
        rated current, +-10 mA is common): u = I / full scale * u_max. Also read from the
        metadata line ``# u_full_scale_mA: 10``.
    """

    min_samples: int = 100
    dt_tolerance: float = 0.05
    p_min: float = -5e5
    p_max_factor: float = 1.5
    x_margin: float = 0.005
    delimiter: str | None = None
    decimal: str | None = None
    plausibility: bool = True
    payload_max_kg: float = PAYLOAD_MAX_KG
    supply_range_pa: tuple = (SUPPLY_MIN_PA, SUPPLY_MAX_PA)
    resample: float | None = None
    max_gap_s: float = MAX_GAP_S
    u_full_scale_ma: float | None = None

    def __post_init__(self):
        if self.resample is not None and not (math.isfinite(self.resample) and 0 < self.resample <= 0.05):
            raise InputError(f"resample period must be in (0, 0.05] s, got {self.resample!r}",
                             field="resample")
        if not (math.isfinite(self.max_gap_s) and self.max_gap_s > 0):
            raise InputError(f"must be > 0 s, got {self.max_gap_s!r}", field="max_gap_s")
        if self.u_full_scale_ma is not None and not (math.isfinite(self.u_full_scale_ma)
                                                     and self.u_full_scale_ma > 0):
            raise InputError(f"must be > 0 mA, got {self.u_full_scale_ma!r}", field="u_full_scale_ma")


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
    #: The desired position of a closed-loop run (m), for ``hydroarc replay``.
    xd: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)
    #: File line number of each data row (for error messages about a sample).
    lines: np.ndarray | None = None
    #: Unique id among the logs of one identification (set by it; see
    #: :func:`identification.excitation.assign_ids`); None: the file stem.
    log_id: str | None = None

    @property
    def name(self) -> str:
        return self.log_id if self.log_id is not None else Path(self.path).stem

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
        if "supply_Pa" in self.metadata:
            ctx["Ps"] = float(self.metadata["supply_Pa"])
        if self.ps is not None:
            ctx["Ps"] = float(np.mean(self.ps))
        if self.pr is not None:
            ctx["Pr"] = float(np.mean(self.pr))
        return ctx

    @classmethod
    def from_arrays(cls, t, x, p1, p2, u, *, v=None, ps=None, pr=None, xd=None, units: dict | None = None,
                    metadata: dict | None = None, name: str = "<arrays>",
                    params: PlantParams | None = None,
                    options: LoadOptions = LoadOptions()) -> "Log":
        """A validated log from arrays (for Python users): the checks :func:`load_log` runs
        on a file, on the arrays. ``units`` gives the unit of any column that is not SI
        (``{"x": "mm", "p1": "bar"}``); the arrays are copied, never modified. Raises
        :class:`InputError` naming ``name``, the column and the sample index."""
        params = params if params is not None else PlantParams()
        units = dict(units or {})
        given = {"t": t, "x": x, "p1": p1, "p2": p2, "u": u, "v": v, "ps": ps, "pr": pr, "xd": xd}
        for c in units:
            if c not in KNOWN:
                raise InputError(f"units given for unknown column {c!r}; valid: {', '.join(KNOWN)}",
                                 name, field=c)
        data, n, declared = {}, None, {}
        for c, arr in given.items():
            if arr is None:
                if c in units:
                    raise InputError("a unit is given but the column is not", name, field=c)
                continue
            try:
                a = np.array(arr, dtype=np.float64)  # a copy
            except (TypeError, ValueError) as e:
                raise InputError(f"not an array of numbers: {e}", name, field=c) from None
            if a.ndim != 1:
                raise InputError(f"must be one-dimensional, has shape {a.shape}", name, field=c)
            if n is None:
                n = a.size
            elif a.size != n:
                raise InputError(f"has {a.size} samples, t has {n}", name, field=c)
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise InputError(f"sample {bad[0]}: {a[bad[0]]!r} is not a finite number (NaN or inf)",
                                 name, field=c)
            if c in units:
                try:
                    a *= U.factor(c, units[c])
                except KeyError:
                    raise InputError(f"unknown unit {units[c]!r} for column {c!r}; valid: "
                                     f"{U.valid(c)}", name, field=c) from None
                declared[c] = U.normalise(units[c])
            data[c] = a
        if n < options.min_samples:
            raise InputError(f"too few samples: {n} (at least {options.min_samples} needed)", name)
        meta = dict(metadata or {})
        check_metadata(meta, name, {}, options)
        log = cls(path=name, metadata=meta, lines=None, **data)
        cols = {c: Column(c, -1, 1.0, c, declared.get(c)) for c in data}
        check_values(log, cols, params, options)
        return log



def load_log(path, params: PlantParams | None = None, column_map: dict | None = None,
             options: LoadOptions = LoadOptions(), payload_kg: float | None = None) -> Log:
    """Read and validate one log (CSV, gzip-compressed CSV or Parquet; see the module
    docstring for the format).

    ``params`` gives the supply pressure, stroke and valve limit for the range checks
    (defaults: the bundled plant). ``column_map`` maps file column names to canonical ones,
    optionally with a unit (``{"pos_mm": "x[mm]"}``, see :func:`parse_column_map`).
    ``payload_kg``: the run's payload when the file does not say it (a metadata line that
    says otherwise is an error). Raises :class:`InputError` naming file, line and column.
    """
    params = params if params is not None else PlantParams()
    column_map = column_map or {}
    path = Path(path)
    try:
        raw = read_table(path, column_map, options)
    except FileNotFoundError:
        raise InputError("file not found", path) from None
    except IsADirectoryError:
        raise InputError("is a folder, not a log file", path) from None
    except OSError as e:
        raise InputError(f"cannot read: {e}", path) from None
    meta, cols = raw.metadata, dict(raw.cols)
    if payload_kg is not None:
        given = meta.get("payload_kg")
        if given is not None and not (isinstance(given, (int, float)) and not isinstance(given, bool)
                                      and math.isclose(float(given), payload_kg, rel_tol=1e-9)):
            raise InputError(f"--payload-kg gives {payload_kg:g} kg, the file's metadata "
                             f"{given!r}: drop one", path, field="payload_kg",
                             line=raw.meta_lines.get("payload_kg"))
        meta["payload_kg"] = float(payload_kg)
    check_metadata(meta, path, raw.meta_lines, options)
    columns, lines = raw.columns, raw.lines
    n = columns["t"].shape[0]
    if n < options.min_samples:
        raise InputError(f"too few samples: {n} (at least {options.min_samples} needed)", path,
                         line=int(lines[-1]) if lines is not None and n else None)
    for c in cols.values():
        arr = columns[c.canon]
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            i = int(bad[0])
            where = {"line": int(lines[i])} if lines is not None else {}
            raise InputError(f"{arr[i]!r} is not a finite number (NaN or inf)"
                             + ("" if lines is not None else f" (sample {i})"), path,
                             field=c.raw, **where)
    cols["u"] = _command_column(cols["u"], params, options, meta, raw.meta_lines, path)
    data = {}
    for c in cols.values():
        arr = columns[c.canon]
        if c.canon == "t" and raw.iso_time:
            factor = 1.0
        else:
            factor = c.factor
        if factor != 1.0:
            with np.errstate(over="ignore"):  # 1e306 bar: inf Pa, refused by the range checks
                arr *= factor
        data[c.canon] = arr
    t = data["t"]
    if raw.iso_time:
        meta.setdefault("time", "ISO-8601 time stamps, from the first sample")
    elif t.size and t[0] > EPOCH_MIN_S:
        meta.setdefault("t0_epoch_s", float(t[0]))
        data["t"] = t - t[0]
    if options.resample is not None:
        data, lines = resample(data, options.resample, options.max_gap_s, lines, path,
                               cols["t"].raw)
        meta.setdefault("resampled", f"to {options.resample:g} s: x, p linear, u held; "
                                     f"gaps up to {options.max_gap_s:g} s")
    log = Log(path=str(path), metadata=meta, lines=lines, **data)
    check_values(log, cols, params, options)
    return log


def _command_column(col: Column, params, options, meta, meta_lines, path) -> Column:
    """The u column with its factor to volts: % of u_max, or mA over a stated full scale."""
    if col.unit == "%":
        return Column(col.canon, col.index, float(params.u_max) / 100.0, col.raw, col.unit)
    if col.unit == "mA":
        fs = options.u_full_scale_ma
        key = next((k for k in meta if k.lower() in ("u_full_scale_ma", "full_scale_ma")), None)
        if fs is None and key is not None:
            v = meta[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise InputError(f"metadata {key} must be a current > 0 in mA, got {v!r}", path,
                                 field=key, line=meta_lines.get(key))
            fs = float(v)
        if fs is None:
            raise InputError("the command is in mA: state the current that means the full "
                             f"command u_max = {float(params.u_max):g} V (the valve's rated current), "
                             "with --u-full-scale-ma 10 or a metadata line '# u_full_scale_mA: 10'",
                             path, field=col.raw)
        return Column(col.canon, col.index, float(params.u_max) / fs, col.raw, col.unit)
    return col


def resample(data: dict, period: float, max_gap: float, lines=None, path=None,
             t_field: str = "t"):
    """The log's columns on t0, t0 + period, ... (SI arrays in ``data``): x, p1, p2, v, ps, pr
    linearly interpolated, the command u held (zero-order hold: each command holds until the
    next sample, as the valve saw it). A gap above ``max_gap`` (s) or a time that does not
    increase is an InputError naming the line. Returns (data, lines of the sample each new
    row takes its command from)."""
    t = data["t"]
    dt = np.diff(t)
    where = (lambda i: {"line": int(lines[i])}) if lines is not None else (lambda i: {})
    at = (lambda i: "") if lines is not None else (lambda i: f" (sample {i})")
    if dt.size and dt.min() <= 0:
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise InputError(f"time does not increase: t = {t[i]!r} s after {t[i - 1]!r} s{at(i)}",
                         path, field=t_field, **where(i))
    if dt.size and dt.max() > max_gap:
        i = int(np.argmax(dt)) + 1
        raise InputError(f"a gap of {dt[i - 1] * 1e3:.4g} ms before this row is longer than the "
                         f"{max_gap * 1e3:g} ms that resampling bridges (interpolation would "
                         f"invent the motion in it): split the log there, or raise --max-gap"
                         f"{at(i)}", path, field=t_field, **where(i))
    n = int(np.floor((t[-1] - t[0]) / period + 1e-9)) + 1
    grid = t[0] + period * np.arange(n)
    k = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 1)
    out = {"t": grid}
    for c, a in data.items():
        if c == "t":
            continue
        out[c] = a[k] if c == "u" else np.interp(grid, t, a)
    return out, (lines[k] if lines is not None else None)


def load_logs(paths, params: PlantParams | None = None, column_map: dict | None = None,
              options: LoadOptions = LoadOptions(), payloads: dict | None = None) -> list[Log]:
    """Load and validate every file (folders: their ``*.csv``, ``*.csv.gz`` and ``*.parquet``
    files); the first bad one raises (nothing is computed). ``payloads``: {file: kg} for
    logs whose files do not say their payload (a file is matched by its path or its name)."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("no log files given", field="LOGS")
    expanded = []
    for p in paths:
        if p.is_dir():
            found = sorted(f for pat in ("*.csv", "*.csv.gz", "*.parquet") for f in p.glob(pat))
            if not found:
                raise InputError("folder holds no *.csv, *.csv.gz or *.parquet logs", p)
            expanded.extend(found)
        else:
            expanded.append(p)
    payloads = dict(payloads or {})
    used = set()

    def payload_of(p: Path):
        for key in (str(p), str(p.resolve()) if p.exists() else None, p.name):
            for k, v in payloads.items():
                if key is not None and (k == key or (Path(k).exists() and p.exists()
                                                     and Path(k).resolve() == p.resolve())):
                    used.add(k)
                    return v
        return None

    logs = [load_log(p, params, column_map, options, payload_kg=payload_of(p)) for p in expanded]
    unused = sorted(set(payloads) - used)
    if unused:
        raise InputError(f"--payload-kg names {unused[0]!r}, which is none of the logs",
                         field="--payload-kg")
    rates = {round(lg.Ts, 9) for lg in logs}
    if len(rates) > 1:
        raise InputError(f"logs have different sample intervals {sorted(rates)} s; resample them "
                         "to one rate (--resample)", logs[0].path)
    return logs
