"""The CSV log format: reading, unit conversion, validation and plausibility checks.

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

What real loggers write is read too: ``,``, ``;`` or tab as the delimiter (detected from the
header and the first data row), decimal commas (with ``;`` or tab), a units row under the
header (``s;mm;bar`` or ``[s];[mm];[bar]``), units in the column map (``pos_mm=x[mm]``), a
UTF-8 byte order mark, quoted fields, ``\\r\\n`` line ends and comment lines of any length.

Every problem is an :class:`~hydroarc_jax.errors.InputError` naming the file, the line and the
column, raised before anything is computed, so a bad file in a batch stops the whole batch
and nothing is written. That includes the unit slips that would otherwise come back as a
confident fit (positions in mm under a metre column, pressures in bar under a pascal one,
time in ms under seconds) and metadata outside physical ranges; each message names the
likely cause and the fix.

The numeric block is parsed with numpy on whole blocks of lines (:mod:`.csvblock`), not
cell by cell, and validated on the arrays; the offending line and cell are looked up only
when there is an error to report.
"""

from __future__ import annotations

import collections
import csv
import itertools
import math
import mmap
import os
import re
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hydroarc_jax.errors import InputError
from hydroarc_jax.params import PlantParams

from . import units as U
from .csvblock import PAD, padded, parse_fast

REQUIRED = ("t", "x", "p1", "p2", "u")
OPTIONAL = ("v", "ps", "pr")
KNOWN = REQUIRED + OPTIONAL

#: Accepted units per column (lower case) and their factor to SI (see :mod:`.units`).
UNITS = {c: {u.lower(): f for u, f in U.DIMENSIONS[U.COLUMN_DIMENSION[c]].items()} for c in KNOWN}
#: How each column is written by :func:`write_log` (unit, decimals).
WRITE_FORMAT = {"t": ("s", 4), "x": ("mm", 4), "v": ("mm/s", 3), "p1": ("bar", 4),
                "p2": ("bar", 4), "ps": ("bar", 4), "pr": ("bar", 4), "u": ("V", 5)}

# -- physical bounds of the plausibility checks -------------------------------------------
#: Longest plausible sample interval, s. The valve (10 Hz) and the oil column (tens of Hz)
#: must be seen with several samples per period for the dynamic stage; 50 ms is two samples
#: per valve period, so anything coarser is not a servo-hydraulic log -- typically time in
#: milliseconds under a seconds column (1 kHz read as 1 Hz).
DT_MAX_S = 0.05
#: Shortest plausible sample interval, s (100 kHz). Position and pressure sensors of a
#: hydraulic rig have kHz bandwidths and loggers sample at 1-10 kHz; 1e-6 s is a 1 kHz log in
#: seconds under a milliseconds column.
DT_MIN_S = 1e-5
#: Largest plausible payload, kg. The rig's test payloads are 0-45 kg (the paper); each kg
#: adds 3.2 kg m^2 at the arm's end, so 1000 kg is 40x the arm's own inertia (78.7 kg m^2),
#: more than the cylinder (14 kN at 69 bar) can swing through a test. Larger values are a unit
#: or typing slip (1e6 "kg" is a gram value or a stray exponent).
PAYLOAD_MAX_KG = 1000.0
#: Plausible supply pressure range, Pa. A servovalve's pilot stage needs several bar (5 bar
#: is below any catalogue minimum); 700 bar is the top of industrial hydraulics. Outside this
#: the number is in another unit (69 "Pa" is bar, 6.9e9 is a slip of 1000).
SUPPLY_MIN_PA = 5e5
SUPPLY_MAX_PA = 7e7
#: A chamber whose pressure never exceeds this (Pa, 0.1 bar) over a run while the valve is
#: open cannot be moving the rod: with the valve open both chambers of a valve-controlled
#: cylinder sit between return and supply at what the load and the flow balance set, and
#: the friction alone (about 200 N on 2e-3 m^2) needs 1 bar. Such a peak is a pressure in
#: bar or MPa under a pascal column, or a dead sensor.
P_PEAK_MIN_PA = 1e4
#: Unit hints for a chamber pressure (which unit would make the numbers plausible) look for a
#: peak in [P_HINT_MIN_FRACTION, p_max_factor] x supply: even with no load, a single-rod
#: cylinder's chambers settle at 13-24 % of supply when the rod moves (flow balance with the
#: area ratio), so a peak of a run below 5 % of supply is not the right reading.
P_HINT_MIN_FRACTION = 0.05
#: The command "moves the rod" when |u| exceeds this fraction of the valve limit (2 %, above
#: a servovalve's threshold and null shift of about 1 %) on at least MOVING_FRACTION of the
#: samples. At 0.2 V the bundled valve passes about 6 mm/s of rod speed.
U_MOVING_FRACTION = 0.02
MOVING_FRACTION = 0.05
#: A position range below this (m) while the command moves the rod, that becomes a range
#: inside the stroke when the numbers are read in a 10x-1000x larger unit, is a unit slip
#: (metres logged under a millimetre column): at 6 mm/s for 5 % of even a short log the rod
#: travels more than 1 mm.
X_RANGE_TINY_M = 1e-3
#: Fastest plausible rod speed, m/s (valve-controlled cylinders of this size run below
#: 1 m/s; a larger number is mm/s under a m/s column).
V_MAX_MPS = 5.0

_HEADER_CELL = re.compile(r"^\s*([^\[\]()]*?)\s*(?:[\[(]\s*([^\])]*?)\s*[\])])?\s*$")
_NUMBER = re.compile(r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$|^[+-]?(?:nan|inf|infinity)$",
                     re.IGNORECASE)
_DECIMAL_COMMA_CELL = re.compile(rb"^\s*\"?[+-]?\d*,\d+\"?\s*$")
_SUPPLY_KEY = re.compile(r"^(?:supply[_ ]pressure|p_supply|supply|p_s|ps)"
                         r"(?:\s*[_\[(]\s*([A-Za-z]+)\s*[\])]?)?$", re.IGNORECASE)
_QUANTITY = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-zµ/]*)\s*$")
_DELIMITERS = (",", ";", "\t")
_DELIM_NAMES = {",": "','", ";": "';'", "\t": "tab", " ": "space", "|": "'|'"}
_PREFERRED = {"pressure": ("bar", "MPa", "kPa", "psi", "Pa"), "length": ("mm", "m", "cm"),
              "time": ("ms", "s", "us"), "voltage": ("V", "mV"), "velocity": ("mm/s", "m/s")}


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
    delimiter: ``','``, ``';'``, ``'\\t'`` (or another single character, ``'|'``); None:
        detected from the header and the first data row.
    decimal: ``'.'`` or ``','``; None: a comma when the delimiter is not one and the data
        has commas and no points.
    plausibility: the unit-slip checks (sample interval, pressure peak, position range,
        metadata ranges); turn off only for a rig outside the bounds named in this module.
    payload_max_kg, supply_range_pa: the metadata bounds (see PAYLOAD_MAX_KG, SUPPLY_*_PA).
    block_bytes: size of the blocks the numeric part is parsed in (memory vs. speed).
    threads: threads parsing blocks of a large file at once (None: :func:`default_threads`,
        one per idle CPU, up to 4; 1: none). Small files (under 8 blocks) are parsed in the
        calling thread.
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
    block_bytes: int = 1 << 17
    threads: int | None = None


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
        if "supply_Pa" in self.metadata:
            ctx["Ps"] = float(self.metadata["supply_Pa"])
        if self.ps is not None:
            ctx["Ps"] = float(np.mean(self.ps))
        if self.pr is not None:
            ctx["Pr"] = float(np.mean(self.pr))
        return ctx

    @classmethod
    def from_arrays(cls, t, x, p1, p2, u, *, v=None, ps=None, pr=None, units: dict | None = None,
                    metadata: dict | None = None, name: str = "<arrays>",
                    params: PlantParams | None = None,
                    options: LoadOptions = LoadOptions()) -> "Log":
        """A validated log from arrays (for Python users): the checks :func:`load_log` runs
        on a file, on the arrays. ``units`` gives the unit of any column that is not SI
        (``{"x": "mm", "p1": "bar"}``); the arrays are copied, never modified. Raises
        :class:`InputError` naming ``name``, the column and the sample index."""
        params = params if params is not None else PlantParams()
        units = dict(units or {})
        given = {"t": t, "x": x, "p1": p1, "p2": p2, "u": u, "v": v, "ps": ps, "pr": pr}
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
        _check_metadata(meta, name, {}, options)
        log = cls(path=name, metadata=meta, lines=None, **data)
        cols = {c: _Column(c, -1, 1.0, c, declared.get(c)) for c in data}
        _check_values(log, cols, params, options)
        return log


@dataclass(frozen=True)
class _Column:
    canon: str
    index: int  # cell index in the row (-1: not from a file)
    factor: float  # to SI
    raw: str  # as the header writes it (for messages)
    unit: str | None  # as declared (None: SI by default)


# -- column map ---------------------------------------------------------------------------

def _map_target(target: str, src: str, where=None) -> tuple[str, str | None]:
    m = _HEADER_CELL.match(target)
    canon, unit = (m.group(1), m.group(2)) if m else (target.strip(), None)
    if canon not in KNOWN:
        raise InputError(f"--columns maps {src!r} to unknown column {canon!r}; valid: "
                         f"{', '.join(KNOWN)}", where, field="columns")
    if unit is not None and U.lookup(U.COLUMN_DIMENSION[canon], unit) is None:
        raise InputError(f"--columns {src}={target}: unknown unit {unit!r} for column {canon!r}; "
                         f"valid: {U.valid(canon)}", where, field="columns")
    return canon, unit


def parse_column_map(text: str | None) -> dict:
    """``'time=t,pos_mm=x[mm]'`` -> {'time': 't', 'pos_mm': 'x[mm]'} (file name -> canonical
    name, optionally with the unit the file writes that column in; converted to SI)."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise InputError(f"--columns entry {item!r} is not NAME=COLUMN or NAME=COLUMN[unit]",
                             field="columns")
        src, dst = (s.strip() for s in item.split("=", 1))
        if not src:
            raise InputError(f"--columns entry {item!r} has no file column name", field="columns")
        canon, unit = _map_target(dst, src)
        out[src] = canon if unit is None else f"{canon}[{unit}]"
    return out


# -- metadata -----------------------------------------------------------------------------

def _metadata_value(text: str):
    text = text.strip()
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return float(text)
    except ValueError:
        return text


def _quantity(value, default_unit: str | None, dimension: str):
    """(value in SI, unit as written) of a metadata value such as 69, '69 bar', or None."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        number, unit = float(value), default_unit
    else:
        m = _QUANTITY.match(str(value))
        if not m:
            return None
        number, unit = float(m.group(1)), (m.group(2) or default_unit)
    if unit is None:
        return number, U.SI[dimension]
    hit = U.lookup(dimension, unit)
    if hit is None:
        return None
    return number * hit[1], hit[0]


def _check_metadata(meta: dict, path, meta_lines: dict, opt: LoadOptions):
    """Payload and supply pressure given in the metadata: numbers in physical ranges. A
    recognised supply key (``Ps``, ``supply_bar``, ``supply_pressure: 69 bar``) is stored
    in SI as ``supply_Pa`` (used by :meth:`Log.context` when there is no ``ps`` column)."""
    if "payload_kg" in meta:
        pl = meta["payload_kg"]
        line = meta_lines.get("payload_kg")
        if isinstance(pl, bool) or not isinstance(pl, (int, float)) or not math.isfinite(pl) or pl < 0:
            raise InputError(f"metadata payload_kg must be a number >= 0, got {pl!r}", path,
                             field="payload_kg", line=line)
        meta["payload_kg"] = pl = float(pl)
        if opt.plausibility and pl > opt.payload_max_kg:
            raise InputError(
                f"metadata payload_kg = {pl:.4g} kg is outside the physical range [0, "
                f"{opt.payload_max_kg:g}] kg of this rig (test payloads are tens of kg): a unit "
                "or typing slip (grams? a stray exponent?)", path, field="payload_kg", line=line)
    supply = None  # (value in Pa, key)
    for key in list(meta):
        m = _SUPPLY_KEY.match(key.strip())
        if not m:
            continue
        line = meta_lines.get(key)
        q = _quantity(meta[key], m.group(1), "pressure")
        if q is None and isinstance(meta[key], str) and not re.match(r"\s*[+-]?\.?\d", meta[key]):
            continue  # a description ("supply: HPU 3"), not a pressure
        if q is None:
            raise InputError(f"metadata {key} must be a pressure (a number with an optional unit: "
                             f"{', '.join(U.DIMENSIONS['pressure'])}), got {meta[key]!r}", path,
                             field=key, line=line)
        ps, unit = q
        lo, hi = opt.supply_range_pa
        if not math.isfinite(ps) or (opt.plausibility and not lo <= ps <= hi):
            fits = _fits("pressure", ps, unit, lo, hi)
            hint = (f": is it in {' or '.join(fits)}? write the unit, e.g. '# supply_{fits[0]}: "
                    f"{ps / U.lookup('pressure', unit)[1]:g}'") if fits else ": check the value and the unit"
            raise InputError(
                f"metadata supply pressure {key} = {meta[key]!r} ({ps:.4g} Pa) is outside the "
                f"physical range [{lo:.3g}, {hi:.3g}] Pa{hint}", path, field=key, line=line)
        if supply is not None and not math.isclose(ps, supply[0], rel_tol=1e-9):
            raise InputError(f"metadata gives two supply pressures: {supply[1]} ({supply[0]:.4g} Pa) "
                             f"and {key} ({ps:.4g} Pa)", path, field=key, line=line)
        supply = (ps, key)
    if supply is not None:
        meta["supply_Pa"] = supply[0]


# -- header -------------------------------------------------------------------------------

def _split(line: str, delim: str) -> list[str]:
    try:
        return next(csv.reader([line], delimiter=delim, quotechar='"', skipinitialspace=True))
    except (csv.Error, StopIteration):
        return line.split(delim)


def _detect_delimiter(header: str, data: str | None, path, header_line: int, data_line):
    """The delimiter that splits the header and the first data row into the same number of
    cells (at least 2); the most cells wins."""
    counts = {}
    best = None
    for d in _DELIMITERS:
        nh = len(_split(header, d))
        nd = len(_split(data, d)) if data is not None else nh
        counts[d] = (nh, nd)
        if nh >= 2 and nh == nd and (best is None or nh > counts[best][0]):
            best = d
    if best is not None:
        return best
    split = [(d, nh, nd) for d, (nh, nd) in counts.items() if nh >= 2]
    if not split:
        return None  # one cell: the header check names the missing columns and this
    desc = "; ".join(f"{_DELIM_NAMES[d]}: {nh} header cells, {nd} in line {data_line}"
                     for d, nh, nd in split)
    raise InputError(f"cannot tell the delimiter: no ',', ';' or tab splits the header and the "
                     f"first data row into the same number of cells ({desc}); a decimal comma "
                     "needs ';' or tab as the delimiter; or set LoadOptions(delimiter=...)",
                     path, line=data_line)


def _looks_like_units_row(cells: list[str]) -> bool:
    vals = [c.strip().strip('"').strip() for c in cells]
    if any(_NUMBER.match(v.replace(",", ".")) for v in vals if v):
        return False
    named = [v for v in vals if v]
    return bool(named) and all(U.is_unit(v) for v in named)


def _parse_header(cells, path, line, column_map, delim, units_row=None, units_line=None):
    """Map header cells to columns: {canonical name: _Column}."""
    if len(cells) == 1:
        raise InputError(f"missing required column(s) {list(REQUIRED)}: the header {cells[0].strip()!r} "
                         "is one cell (no ',', ';' or tab in it); set the delimiter "
                         "(LoadOptions(delimiter=...))", path, field=REQUIRED[0], line=line)
    cols = {}
    for j, raw in enumerate(cells):
        raw = raw.strip()
        m = _HEADER_CELL.match(raw)
        if not raw:
            continue  # an empty header cell (a trailing delimiter): an ignored column
        if not m or not m.group(1):
            raise InputError(f"cannot read column name {raw!r}", path, field=f"column {j + 1}", line=line)
        name, unit = m.group(1), m.group(2)
        given = []  # (unit, where it was given)
        if unit is not None:
            given.append((unit, "the header", line))
        target = column_map.get(raw, column_map.get(name))
        if target is not None:
            canon, map_unit = _map_target(target, name, path)
            if map_unit is not None:
                given.append((map_unit, "--columns", line))
        else:
            canon = name
        if canon not in KNOWN:
            continue  # extra columns (a trigger, a temperature ...) are ignored
        if units_row is not None and j < len(units_row) and units_row[j].strip().strip('"').strip():
            given.append((units_row[j].strip().strip('"'), "the units row", units_line))
        if canon in cols:
            raise InputError(f"column {canon!r} appears twice", path, field=raw, line=line)
        factor, declared = 1.0, None
        for u, where, uline in given:
            if U.normalise(u) in ("-", "1", ""):
                continue
            hit = U.lookup(U.COLUMN_DIMENSION[canon], u)
            if hit is None:
                raise InputError(f"unknown unit {U.normalise(u)!r} for column {canon!r} (in {where}); "
                                 f"valid: {U.valid(canon)}", path, field=raw, line=uline)
            if declared is not None and hit[1] != factor:
                raise InputError(f"column {canon!r} is given two units: {declared!r} and "
                                 f"{hit[0]!r} (in {where})", path, field=raw, line=uline)
            factor, declared = hit[1], hit[0]
        cols[canon] = _Column(canon, j, factor, raw, declared)
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        found = ", ".join(c.strip() for c in cells)
        raise InputError(f"missing required column(s) {missing} (header read with delimiter "
                         f"{_DELIM_NAMES.get(delim, repr(delim))}: {found}); map other names with "
                         f"--columns NAME={missing[0]}", path, field=missing[0], line=line)
    return cols


# -- reading ------------------------------------------------------------------------------

class _Reader:
    """Lines of the head of a binary file (metadata, header, units row), then whole-line
    blocks of the rest."""

    def __init__(self, f, path):
        self.f, self.path, self.lineno = f, path, 0
        self.pushed: list[bytes] = []

    def line(self) -> bytes | None:
        raw = self.f.readline()
        if not raw:
            return None
        self.lineno += 1
        if self.lineno == 1:
            if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
                raise InputError("the file is UTF-16 text; save it as UTF-8 or ASCII", self.path, line=1)
            if raw.startswith(b"\xef\xbb\xbf"):
                raw = raw[3:]  # UTF-8 byte order mark
        return raw

    def blocks(self, size: int):
        """Blocks of whole lines, each ending in \\n, read straight into a padded array (see
        :class:`_Block`); the first line number of the first block is ``lineno + 1`` when
        this is called."""
        carry = b"".join(self.pushed)
        self.pushed = []
        while True:
            k = len(carry)
            want = max(size, k)  # a very long line: read more each time (no quadratic copying)
            buf = np.empty(PAD + k + want + PAD, np.uint8)
            buf[:PAD] = 10
            if k:
                buf[PAD:PAD + k] = np.frombuffer(carry, np.uint8)
            got = self.f.readinto(memoryview(buf)[PAD + k:PAD + k + want]) or 0
            total = k + got
            if got == 0:
                if total:
                    buf[PAD + total] = 10  # the last line had no newline
                    yield _Block(buf, total + 1)
                return
            cut = _last_newline(buf[PAD:PAD + total])
            if cut < 0:
                carry = buf[PAD:PAD + total].tobytes()  # inside a very long line (a comment)
                continue
            carry = buf[PAD + cut + 1:PAD + total].tobytes()
            buf[PAD + cut + 1:PAD + cut + 1 + PAD] = 10
            yield _Block(buf, cut + 1)


class _Block:
    """Whole lines in ``buf[PAD:PAD + n]``, with PAD bytes of newlines before and after (what
    :func:`parse_fast` reads around its tokens)."""

    __slots__ = ("buf", "n")

    def __init__(self, buf: np.ndarray, n: int):
        self.buf, self.n = buf, n

    @property
    def data(self) -> np.ndarray:
        return self.buf[PAD:PAD + self.n]

    def bytes(self) -> bytes:
        return self.data.tobytes()


def _last_newline(a: np.ndarray) -> int:
    """Index of the last newline in ``a``, -1 if none (looks at the tail first)."""
    for w in (256, 8192):
        if a.size > w:
            hit = np.flatnonzero(a[a.size - w:] == 10)
            if hit.size:
                return a.size - w + int(hit[-1])
    hit = np.flatnonzero(a == 10)
    return int(hit[-1]) if hit.size else -1


def _text(raw: bytes) -> str:
    return raw.decode("utf-8", errors="replace").rstrip("\r\n")


def _is_blank_or_comment(text: str) -> bool:
    s = text.strip()
    return not s or s.startswith("#")




_MAPPED_MIN_BYTES = 32 << 20


def _empty(n: int, dtype) -> np.ndarray:
    """An uninitialised array whose pages become resident only when written (so a generous
    capacity costs address space only). A large one is a plain anonymous mapping rather than
    numpy's allocation: numpy advises its large arrays to transparent huge pages, and where
    the kernel compacts memory synchronously for those (THP defrag=madvise, common in VMs)
    first-touching a 10 M-row log's 440 MB cost 1.1 s of kernel time in one run and 0.06 s in
    the next (measured); 4 kB pages cost a steady 0.2 s."""
    nbytes = n * np.dtype(dtype).itemsize
    if nbytes >= _MAPPED_MIN_BYTES:
        try:
            return np.frombuffer(mmap.mmap(-1, nbytes), dtype, count=n)
        except (OSError, ValueError):
            pass
    return np.empty(n, dtype)


class _Sink:
    """Growable float64 columns and int32 line numbers. The capacity is an estimate from the
    file size (no reallocation in the usual case); ``finish`` returns views of the filled
    part."""

    def __init__(self, k: int, cap: int):
        self.cols = [_empty(cap, np.float64) for _ in range(k)]
        self.lines = _empty(cap, np.int32)  # line numbers below 2**31: half the memory of int64
        self.n, self.cap = 0, cap

    def _grow(self, need: int):
        cap = max(need, int(self.cap * 1.5) + 1024)
        for i, c in enumerate(self.cols):
            new = _empty(cap, np.float64)
            new[:self.n] = c[:self.n]
            self.cols[i] = new
        new = _empty(cap, np.int32)
        new[:self.n] = self.lines[:self.n]
        self.lines = new
        self.cap = cap

    def add(self, values: np.ndarray, sel, first: int, rows: np.ndarray | None):
        """Rows of a block whose first line is ``first``; ``rows``: each row's line offset
        (None: consecutive lines)."""
        m = values.shape[0]
        if self.n + m > self.cap:
            self._grow(self.n + m)
        for col, j in zip(self.cols, sel):
            col[self.n:self.n + m] = values[:, j]
        out = self.lines[self.n:self.n + m]
        if rows is None:
            out[:] = np.arange(first, first + m)
        else:
            np.add(rows, first, out=out)
        self.n += m

    def finish(self):
        n = self.n
        if n < self.cap // 2:  # a wild over-estimate (a file mostly comments): give it back
            return [c[:n].copy() for c in self.cols], self.lines[:n].copy()
        return [c[:n] for c in self.cols], self.lines[:n]


class _RowError(Exception):
    """A problem in one row of a block: ``row`` is the line's offset in the block (the caller,
    which knows where the block starts, raises the InputError with the file's line)."""

    def __init__(self, message: str, row: int, field: str | None = None):
        super().__init__(message)
        self.message, self.row, self.field = message, row, field


class _BlockParser:
    """Parses blocks of whole lines; safe to call from several threads at once (numpy
    releases the GIL in every heavy step of :func:`parse_fast` and ``np.loadtxt``'s I/O)."""

    def __init__(self, path, delim: str, decimal: str, ncells: int, cols: dict, first_block: bytes):
        # first_block: the first block's bytes
        self.path, self.delim, self.decimal, self.ncells = path, delim, decimal, ncells
        self.dbyte = ord(delim) if len(delim.encode()) == 1 else None
        self.cols = list(cols.values())
        self.sel = [c.index for c in self.cols]
        # What the first block has, every block is cleaned of before the fast parser.
        self.crlf, self.quotes = b"\r" in first_block, b'"' in first_block

    def _fast(self, block: bytes):
        if self.dbyte is None:
            return None
        if self.quotes:
            block = block.replace(b'"', b"")
        return parse_fast(padded(block), len(block), self.dbyte, self.ncells)

    def parse(self, blk: _Block):
        """(values with a column per cell (the used ones filled), offset of each row's line in
        the block or None when every line is a row, number of lines in the block)."""
        if self.decimal == ",":
            a = blk.data
            a[a == 44] = 46  # decimal commas -> points, in place
        if self.crlf or self.quotes:
            block = blk.bytes()
            if self.crlf:
                block = block.replace(b"\r", b"")
            fast = self._fast(block)
        else:
            block = None
            fast = None if self.dbyte is None else parse_fast(blk.buf, blk.n, self.dbyte, self.ncells)
        if fast is not None:  # the usual block: nothing but numbers
            return fast, None, fast.shape[0]
        # Comments, blank lines, stray CRs or quotes; else np.loadtxt or the error.
        block = (block if block is not None else blk.bytes()).replace(b"\r", b"")
        raw = block.split(b"\n")[:-1]
        keep = [i for i, ln in enumerate(raw) if ln.strip() and not ln.lstrip().startswith(b"#")]
        if not keep:
            return None, None, len(raw)
        if len(keep) < len(raw):
            block = b"\n".join([raw[i] for i in keep]) + b"\n"
        lines = np.asarray(keep, np.int64)
        fast = self._fast(block.replace(b'"', b"") if b'"' in block else block)
        if fast is not None and fast.shape[0] == len(keep):
            return fast, lines, len(raw)
        values, lines = self._slow(block, lines)
        return values, lines, len(raw)

    def _slow(self, block: bytes, lines: np.ndarray):
        """np.loadtxt on the block (exponents, blanks, quotes with delimiters, NaN ...), after
        dropping empty rows and checking the cell count of every row."""
        text = block.decode("utf-8", errors="replace").split("\n")[:-1]
        d = self.delim
        keep = [i for i, ln in enumerate(text) if ln.replace(d, "").replace('"', "").strip()]
        if len(keep) < len(text):
            text = [text[i] for i in keep]
            lines = lines[keep]
        if not text:
            return None, None
        quoted = b'"' in block
        for i, ln in enumerate(text):
            n = len(_split(ln, d)) if quoted and '"' in ln else ln.count(d) + 1
            if n != self.ncells:
                raise _RowError(f"expected {self.ncells} cells, found {n}", int(lines[i]))
        try:
            arr = np.loadtxt(text, delimiter=d, usecols=self.sel, quotechar='"', comments=None,
                             dtype=np.float64, ndmin=2)
        except ValueError as e:
            self._diagnose(text, lines)
            raise _RowError(f"cannot read the numbers: {e}", int(lines[0])) from None
        # loadtxt's columns are in usecols order: make them addressable by cell index
        full = np.empty((arr.shape[0], self.ncells))
        full[:, self.sel] = arr
        return full, lines

    def _diagnose(self, text, lines):
        old = csv.field_size_limit()
        csv.field_size_limit(min(sys.maxsize, 2 ** 31 - 1))
        try:
            for i, ln in enumerate(text):
                cells = _split(ln, self.delim)
                for c in self.cols:
                    cell = cells[c.index].strip()
                    if not _NUMBER.match(cell):
                        shown = cell.replace(".", ",") if self.decimal == "," else cell
                        raise _RowError(f"not a number: {shown!r}", int(lines[i]), c.raw)
        finally:
            csv.field_size_limit(old)


def load_log(path, params: PlantParams | None = None, column_map: dict | None = None,
             options: LoadOptions = LoadOptions()) -> Log:
    """Read and validate one CSV log (see the module docstring for the format).

    ``params`` gives the supply pressure, stroke and valve limit for the range checks
    (defaults: the bundled plant). ``column_map`` maps file column names to canonical ones,
    optionally with a unit (``{"pos_mm": "x[mm]"}``, see :func:`parse_column_map`). Raises
    :class:`InputError` naming file, line and column on any problem.
    """
    params = params if params is not None else PlantParams()
    column_map = column_map or {}
    path = Path(path)
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise InputError("file not found", path) from None
    except OSError as e:
        raise InputError(f"cannot read: {e}", path) from None
    try:
        with f:
            return _load(f, path, params, column_map, options)
    except OSError as e:
        raise InputError(f"cannot read: {e}", path) from None


def _load(f, path, params, column_map, options) -> Log:
    rd = _Reader(f, path)
    metadata: dict = {}
    meta_lines: dict = {}
    seen: dict = {}
    header = None
    nonblank = False
    while True:
        raw = rd.line()
        if raw is None:
            break
        text = _text(raw)
        s = text.strip()
        if not s:
            continue
        nonblank = True
        if s.startswith("#"):
            body = s[1:]
            if ":" in body:
                key, value = body.split(":", 1)
                key = key.strip()
                if key:
                    low = key.lower()
                    if low in seen:
                        raise InputError(f"metadata key {key!r} appears twice (lines {seen[low]} and "
                                         f"{rd.lineno}); keep one", path, field=key, line=rd.lineno)
                    seen[low] = rd.lineno
                    metadata[key] = _metadata_value(value)
                    meta_lines[key] = rd.lineno
            continue
        header, header_line = text, rd.lineno
        break
    if header is None:
        raise InputError("no header row (only comments)" if nonblank else "empty file", path, line=1)
    _check_metadata(metadata, path, meta_lines, options)

    # The first row after the header: a units row, or the first data row.
    nxt, nxt_line = None, None
    while True:
        raw = rd.line()
        if raw is None:
            break
        text = _text(raw)
        if _is_blank_or_comment(text):
            continue
        nxt, nxt_line = raw, rd.lineno
        break
    delim = options.delimiter
    if delim is not None and (len(delim) != 1 or delim in '"\r\n#'):
        raise InputError(f"the delimiter must be one character (not a quote, '#' or a line end), "
                         f"got {delim!r}", path, field="delimiter")
    if delim is None:
        delim = _detect_delimiter(header, _text(nxt) if nxt is not None else None, path,
                                  header_line, nxt_line) or ","
    cells = _split(header, delim)
    units_row = units_line = None
    if nxt is not None:
        first_cells = _split(_text(nxt), delim)
        if _looks_like_units_row(first_cells):
            units_row, units_line = first_cells, nxt_line
            nxt = None
    cols = _parse_header(cells, path, header_line, column_map, delim, units_row, units_line)
    if units_row is not None and len(units_row) != len(cells):
        raise InputError(f"the units row has {len(units_row)} cells, the header {len(cells)}",
                         path, line=units_line)
    if nxt is not None:
        rd.pushed.append(nxt if nxt.endswith(b"\n") else nxt + b"\n")
        rd.lineno -= 1  # the pushed line is read again as the first of the data blocks

    decimal = options.decimal
    if decimal not in (None, ".", ","):
        raise InputError(f"decimal must be '.' or ',', got {decimal!r}", path, field="decimal")
    if decimal == "," and delim == ",":
        raise InputError("a decimal comma needs ';' or tab as the delimiter", path, field="decimal")
    sink = None
    last_line = units_line or header_line
    first = rd.lineno + 1
    blocks = rd.blocks(max(1024, int(options.block_bytes)))
    block0 = next(blocks, None)
    if block0 is not None:
        head = block0.bytes()
        if decimal is None:
            decimal = _detect_decimal(head, delim)
        parser = _BlockParser(path, delim, decimal, len(cells), cols, head)
        del head
        try:
            size = path.stat().st_size
        except OSError:
            size = block0.n
        for values, rows, nlines in _parsed(parser, block0, blocks, size, options.threads, first):
            if values is not None:
                if sink is None:
                    per_row = max(block0.n / max(values.shape[0], 1), 1.0)
                    # lines grow as t does (0.001 -> 1234.567): 25 % headroom, untouched if unused
                    sink = _Sink(len(cols), int(size / per_row * 1.25) + values.shape[0] + 16)
                sink.add(values, parser.sel, first, rows)
                last_line = int(sink.lines[sink.n - 1])
            first += nlines
    if sink is None or sink.n == 0:
        raise InputError("no data rows after the header", path, line=units_line or header_line)
    columns, lines = sink.finish()
    if len(lines) < options.min_samples:
        raise InputError(f"too few samples: {len(lines)} (at least {options.min_samples} needed)",
                         path, line=last_line)
    data = {}
    for c, arr in zip(cols.values(), columns):
        if not np.isfinite(arr).all():
            i = int(np.flatnonzero(~np.isfinite(arr))[0])
            raise InputError(f"{arr[i]!r} is not a finite number (NaN or inf)", path, field=c.raw,
                             line=int(lines[i]))
        if c.factor != 1.0:
            with np.errstate(over="ignore"):  # 1e306 bar: inf Pa, refused by the range checks
                arr *= c.factor
        data[c.canon] = arr
    log = Log(path=str(path), metadata=metadata, lines=lines, **data)
    _check_values(log, cols, params, options)
    return log


def default_threads() -> int:
    """Threads that parse a large log when ``LoadOptions.threads`` is None: one per idle CPU
    (the CPUs less the 1-minute load average), at most 4, at least 1. On a machine whose
    cores are busy, threads only fight over the GIL between numpy calls: measured on a shared
    2-core VM at load 8, two threads took 0.35 s wall and 0.29 s CPU for a 1 M-row log where
    one took 0.24 s and 0.21 s (benchmarks/identify_loader.py); in a quieter spell two
    threads were 2.3x faster than np.loadtxt. (In a container the load average and the CPU
    count may be the host's: set ``LoadOptions.threads`` there.)"""
    n = os.cpu_count() or 1
    try:
        busy = int(os.getloadavg()[0])
    except (AttributeError, OSError):  # no load average (Windows)
        busy = 0
    return max(1, min(4, n - busy))


def _parsed(parser: _BlockParser, block0: _Block, blocks, size: int, threads: int | None,
            first: int):
    """Each block's parse, in file order (the first block's first line is ``first``); on a
    pool of threads for a large file. A row error becomes an InputError naming the file's
    line; the blocks before it have parsed cleanly."""
    workers = threads if threads is not None else default_threads()
    base = first

    def result(item):
        try:
            return item.result() if isinstance(item, Future) else parser.parse(item)
        except _RowError as e:
            raise InputError(e.message, parser.path, field=e.field, line=base + e.row) from None

    if workers <= 1 or size < 8 * max(block0.n, 1):
        for b in itertools.chain([block0], blocks):
            res = result(b)
            base += res[2]
            yield res
        return
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="hydroarc-log") as ex:
        pending: collections.deque = collections.deque()
        try:
            for b in itertools.chain([block0], blocks):
                pending.append(ex.submit(parser.parse, b))
                if len(pending) >= 2 * workers:  # bounded: at most 2 blocks per thread in memory
                    res = result(pending.popleft())
                    base += res[2]
                    yield res
            while pending:
                res = result(pending.popleft())
                base += res[2]
                yield res
        finally:
            for f in pending:
                f.cancel()


def _detect_decimal(block: bytes, delim: str) -> str:
    """',' when the delimiter is not a comma and the data rows have commas and no points."""
    if delim == "," or b"," not in block:
        return "."
    sample = block[:1 << 16]
    rows = [ln for ln in sample.split(b"\n") if ln.strip() and not ln.lstrip().startswith(b"#")]
    data = b"\n".join(rows)
    if b"." in data:
        return "."
    dbyte = delim.encode()
    for ln in rows[:50]:
        if any(_DECIMAL_COMMA_CELL.match(c) for c in ln.split(dbyte)):
            return ","
    return "."


# -- checks -------------------------------------------------------------------------------

def _where(log: Log, i: int) -> dict:
    return {"line": int(log.lines[i])} if log.lines is not None else {}


def _at(log: Log, i: int) -> str:
    return "" if log.lines is not None else f" (sample {i})"


def _fits(dimension: str, value_si: float, declared: str | None, lo: float, hi: float) -> list:
    """The units (in order of how often loggers use them) in which the numbers behind
    ``value_si`` (read in ``declared``, None = SI) would fall into [lo, hi]."""
    f_decl = U.lookup(dimension, declared)[1] if declared else 1.0
    number = value_si / f_decl
    out = []
    for u in _PREFERRED.get(dimension, ()):
        hit = U.lookup(dimension, u)
        if hit is not None and hit[1] != f_decl and lo <= number * hit[1] <= hi:
            out.append(hit[0])
    return out


def _advice(column: str, fits: list, declared: str | None, dimension: str) -> str:
    """': is the column in bar (no unit, read as Pa)? write p1[bar]' (or '')."""
    if not fits:
        return ""
    shown = f"{declared} declared" if declared else f"no unit, read as {U.SI[dimension]}"
    return (f": is the column in {' or '.join(fits)} ({shown})? write "
            + " or ".join(f"{column}[{u}]" for u in fits))


_TIME_NAMES = {"ms": "milliseconds", "s": "seconds", "us": "microseconds"}


def _diff_range(t: np.ndarray, chunk: int = 1 << 18) -> tuple[float, float]:
    """min and max of np.diff(t), a chunk at a time (no temporary the size of the log)."""
    lo, hi = np.inf, -np.inf
    for i in range(0, max(t.size - 1, 0), chunk):
        d = np.diff(t[i:i + chunk + 1])
        lo, hi = min(lo, float(d.min())), max(hi, float(d.max()))
    return lo, hi


def _median_inplace(a: np.ndarray) -> float:
    """np.median(a), partitioning ``a`` itself (no copy of a 10 M-sample array)."""
    n = a.size
    k = n // 2
    if n % 2:
        a.partition(k)
        return float(a[k])
    a.partition((k - 1, k))
    return float(0.5 * (a[k - 1] + a[k]))


def _check_values(log: Log, cols: dict, params: PlantParams, opt: LoadOptions):
    path = log.path
    raw = {c: cols[c].raw for c in cols}
    unit = {c: cols[c].unit for c in cols}
    t = log.t
    dt_min, dt_max = _diff_range(t)
    if dt_min <= 0:
        i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise InputError(f"time does not increase: t = {t[i]!r} s after {t[i - 1]!r} s{_at(log, i)}",
                         path, field=raw["t"], **_where(log, i))
    if dt_max - dt_min <= opt.dt_tolerance * dt_min:
        # Every interval is within the tolerance of every other, so of the median too,
        # wherever in [dt_min, dt_max] it lies: no need to sort 10 M intervals for it.
        med = 0.5 * (dt_min + dt_max)
    else:
        med = _median_inplace(np.diff(t))
    if opt.plausibility and not DT_MIN_S <= med <= DT_MAX_S:
        fits = _fits("time", med, unit["t"], DT_MIN_S, DT_MAX_S)[:1]
        shown = f"{unit['t']} declared" if unit["t"] else "no unit, read as s"
        hint = (f": time looks like {_TIME_NAMES.get(fits[0], fits[0])} ({shown}): write t[{fits[0]}]"
                if fits else "")
        if med > DT_MAX_S:
            why = (f"longer than {DT_MAX_S:g} s (a servo-hydraulic log samples at 20 Hz or "
                   "faster to see the valve and the oil column)")
        else:
            why = (f"shorter than {DT_MIN_S:g} s (faster than 100 kHz, which no logger of a "
                   "hydraulic rig samples at)")
        raise InputError(f"median sample interval {med:.4g} s is {why}{hint or ': check the time unit'}",
                         path, field=raw["t"], **_where(log, 1))
    tol = opt.dt_tolerance * med
    slack = 1e-9 * med  # the cheap test may only say yes too often; the exact one decides
    off = None
    if dt_min < med - tol + slack or dt_max > med + tol - slack:
        dt = np.diff(t)
        off = np.flatnonzero(np.abs(dt - med) > tol)
    if off is not None and off.size:
        i = int(off[0]) + 1
        raise InputError(
            f"irregular sampling: interval {dt[i - 1] * 1e3:.4g} ms before this row, the median is "
            f"{med * 1e3:.4g} ms (tolerance {opt.dt_tolerance:.0%}); {off.size} such interval(s), "
            f"resample the log to a fixed rate{_at(log, i)}", path, field=raw["t"], **_where(log, i))
    u = log.u
    thr = U_MOVING_FRACTION * float(params.u_max)
    moving = (np.count_nonzero(u > thr) + np.count_nonzero(u < -thr)) >= MOVING_FRACTION * u.size

    # Supply: a ps column's mean, else the metadata's, else the plant's.
    if log.ps is not None:
        ps_mean = float(np.mean(log.ps))
        lo_s, hi_s = opt.supply_range_pa
        if opt.plausibility and not lo_s <= ps_mean <= hi_s:
            hint = _advice("ps", _fits("pressure", ps_mean, unit["ps"], lo_s, hi_s), unit["ps"], "pressure")
            raise InputError(f"supply pressure averages {ps_mean:.4g} Pa, outside the physical range "
                             f"[{lo_s:.3g}, {hi_s:.3g}] Pa{hint or ': check the unit'}", path,
                             field=raw["ps"], **_where(log, 0))
        Ps = ps_mean
    else:
        Ps = float(log.metadata.get("supply_Pa", params.Ps))
    hi_p = opt.p_max_factor * Ps
    lo_hint = P_HINT_MIN_FRACTION * Ps
    for name in ("p1", "p2", "ps", "pr"):
        p = getattr(log, name)
        if p is None:
            continue
        i_lo, i_hi = int(np.argmin(p)), int(np.argmax(p))
        if p[i_lo] < opt.p_min:
            raise InputError(f"pressure {p[i_lo]:.4g} Pa is far below 0 (limit {opt.p_min:.3g} Pa): "
                             f"check the sensor offset and the unit{_at(log, i_lo)}", path,
                             field=raw[name], **_where(log, i_lo))
        if p[i_hi] > hi_p:
            hint = _advice(name, _fits("pressure", float(p[i_hi]), unit[name], lo_hint, hi_p),
                           unit[name], "pressure")
            raise InputError(f"pressure {p[i_hi]:.4g} Pa is above {opt.p_max_factor} x supply "
                             f"({Ps:.4g} Pa){hint or ': check the unit'}{_at(log, i_hi)}", path,
                             field=raw[name], **_where(log, i_hi))
        if opt.plausibility and name in ("p1", "p2") and moving and p[i_hi] < P_PEAK_MIN_PA:
            hint = _advice(name, _fits("pressure", float(p[i_hi]), unit[name], lo_hint, hi_p),
                           unit[name], "pressure")
            raise InputError(f"{name} peaks at {p[i_hi]:.4g} Pa while the command moves the rod (a "
                             f"moving cylinder's chambers reach bars; supply {Ps:.4g} Pa)"
                             f"{hint or ': check the unit and the sensor'}{_at(log, i_hi)}", path,
                             field=raw[name], **_where(log, i_hi))
    x = log.x
    lo, hi = -opt.x_margin, params.stroke + opt.x_margin
    i_lo, i_hi = int(np.argmin(x)), int(np.argmax(x))
    if x[i_lo] < lo or x[i_hi] > hi:
        i = i_lo if x[i_lo] < lo else i_hi
        hint = ""
        if opt.plausibility:
            # Read in another unit, does the whole range fall inside the stroke?
            f_hi = _fits("length", float(x[i_hi]), unit["x"], lo, hi)
            fits = [u for u in _fits("length", float(x[i_lo]), unit["x"], lo, hi) if u in f_hi]
            hint = _advice("x", fits[:1], unit["x"], "length")
        raise InputError(f"position {x[i]:.5g} m is outside the stroke [0, {params.stroke:g}] m "
                         f"(+-{opt.x_margin:g} m){hint or ': check the unit and the zero'}{_at(log, i)}",
                         path, field=raw["x"], **_where(log, i))
    span = float(x[i_hi] - x[i_lo])
    if opt.plausibility and moving and span < X_RANGE_TINY_M:
        f_decl = cols["x"].factor
        for cand in _PREFERRED["length"]:
            f_u = U.lookup("length", cand)[1]
            r = f_u / f_decl
            if r < 10 or r > 1000:
                continue
            if lo <= x[i_lo] * r and x[i_hi] * r <= hi and span * r >= X_RANGE_TINY_M:
                shown = unit["x"] or "no unit, read as m"
                raise InputError(
                    f"position spans only {span * 1e3:.3g} mm while the command moves the rod: the "
                    f"numbers look like {cand} ({shown} declared), which spans {span * r * 1e3:.4g} mm: "
                    f"write x[{cand}]", path, field=raw["x"], **_where(log, i_hi))
    if log.v is not None and opt.plausibility:
        i = int(np.argmax(np.abs(log.v)))
        if abs(log.v[i]) > V_MAX_MPS:
            hint = _advice("v", _fits("velocity", float(abs(log.v[i])), unit["v"], 0.0, V_MAX_MPS)[:1],
                           unit["v"], "velocity")
            raise InputError(f"velocity {log.v[i]:.4g} m/s is faster than {V_MAX_MPS:g} m/s"
                             f"{hint or ': check the unit'}{_at(log, i)}", path, field=raw["v"],
                             **_where(log, i))
    i_lo, i_hi = int(np.argmin(u)), int(np.argmax(u))
    i = i_hi if u[i_hi] >= -u[i_lo] else i_lo
    umax = abs(float(u[i]))
    if umax > 1.5 * params.u_max:
        hint = _advice("u", _fits("voltage", umax, unit["u"], 0.0, 1.5 * params.u_max)[:1], unit["u"],
                       "voltage") if opt.plausibility else ""
        raise InputError(f"valve command {log.u[i]:.4g} V is beyond 1.5 x the valve limit "
                         f"{params.u_max:g} V{hint or ': check the unit'}{_at(log, i)}", path,
                         field=raw["u"], **_where(log, i))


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
