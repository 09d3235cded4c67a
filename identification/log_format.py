"""The text of a log file: metadata lines, the header, a units row, the column map and
the delimiter, turned into column specs (which cell holds which quantity, in which unit)."""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass

from hydroarc_jax.errors import InputError

from . import units as U

REQUIRED = ("t", "x", "p1", "p2", "u")
OPTIONAL = ("v", "ps", "pr", "xd")
KNOWN = REQUIRED + OPTIONAL

#: Accepted units per column (lower case) and their factor to SI (see :mod:`.units`).
UNITS = {c: {u.lower(): f for u, f in U.DIMENSIONS[U.COLUMN_DIMENSION[c]].items()} for c in KNOWN}

_HEADER_CELL = re.compile(r"^\s*([^\[\]()]*?)\s*(?:[\[(]\s*([^\])]*?)\s*[\])])?\s*$")
_NUMBER = re.compile(r"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$|^[+-]?(?:nan|inf|infinity)$",
                     re.IGNORECASE)
_DECIMAL_COMMA_CELL = re.compile(rb"^\s*\"?[+-]?\d*,\d+\"?\s*$")
_DELIMITERS = (",", ";", "\t")
_DELIM_NAMES = {",": "','", ";": "';'", "\t": "tab", " ": "space", "|": "'|'"}


@dataclass(frozen=True)
class Column:
    canon: str
    index: int  # cell index in the row (-1: not from a file)
    factor: float  # to SI
    raw: str  # as the header writes it (for messages)
    unit: str | None  # as declared (None: SI by default)


# -- column map ---------------------------------------------------------------------------

def map_target(target: str, src: str, where=None) -> tuple[str, str | None]:
    m = _HEADER_CELL.match(target)
    canon, unit = (m.group(1), m.group(2)) if m else (target.strip(), None)
    if canon not in KNOWN:
        raise InputError(f"--columns maps {src!r} to unknown column {canon!r}; valid: "
                         f"{', '.join(KNOWN)}", where, field="columns")
    command = canon == "u" and U.normalise(unit or "").lower() in U.COMMAND_UNITS
    if unit is not None and not command and U.lookup(U.COLUMN_DIMENSION[canon], unit) is None:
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
        canon, unit = map_target(dst, src)
        out[src] = canon if unit is None else f"{canon}[{unit}]"
    return out



# -- metadata -----------------------------------------------------------------------------

def metadata_value(text: str):
    text = text.strip()
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return float(text)
    except ValueError:
        return text



# -- header -------------------------------------------------------------------------------

def split_cells(line: str, delim: str) -> list[str]:
    try:
        return next(csv.reader([line], delimiter=delim, quotechar='"', skipinitialspace=True))
    except (csv.Error, StopIteration):
        return line.split(delim)


def detect_delimiter(header: str, data: str | None, path, header_line: int, data_line):
    """The delimiter that splits the header and the first data row into the same number of
    cells (at least 2); the most cells wins."""
    counts = {}
    best = None
    for d in _DELIMITERS:
        nh = len(split_cells(header, d))
        nd = len(split_cells(data, d)) if data is not None else nh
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
                     "needs ';' or tab as the delimiter; or give it: --delimiter CHAR "
                     "(LoadOptions(delimiter=...) in Python)",
                     path, line=data_line)


def looks_like_units_row(cells: list[str]) -> bool:
    vals = [c.strip().strip('"').strip() for c in cells]
    if any(_NUMBER.match(v.replace(",", ".")) for v in vals if v):
        return False
    named = [v for v in vals if v]
    return bool(named) and all(U.is_unit(v) for v in named)


def parse_header(cells, path, line, column_map, delim, units_row=None, units_line=None):
    """Map header cells to columns: {canonical name: Column}."""
    if len(cells) == 1:
        raise InputError(f"missing required column(s) {list(REQUIRED)}: the header {cells[0].strip()!r} "
                         "is one cell (no ',', ';' or tab in it); give the delimiter: --delimiter "
                         "CHAR (LoadOptions(delimiter=...) in Python)", path, field=REQUIRED[0], line=line)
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
            canon, map_unit = map_target(target, name, path)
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
            if canon == "u" and U.normalise(u).lower() in U.COMMAND_UNITS:
                # % of u_max or mA: the factor is the valve's, set when the plant is known
                hit = (U.COMMAND_UNITS[U.normalise(u).lower()], float("nan"))
                if declared is not None and declared != hit[0]:
                    raise InputError(f"column {canon!r} is given two units: {declared!r} and "
                                     f"{hit[0]!r} (in {where})", path, field=raw, line=uline)
                factor, declared = hit[1], hit[0]
                continue
            if hit is None:
                raise InputError(f"unknown unit {U.normalise(u)!r} for column {canon!r} (in {where}); "
                                 f"valid: {U.valid(canon)}", path, field=raw, line=uline)
            if declared is not None and (hit[1] != factor or declared in U.COMMAND_UNITS.values()):
                raise InputError(f"column {canon!r} is given two units: {declared!r} and "
                                 f"{hit[0]!r} (in {where})", path, field=raw, line=uline)
            factor, declared = hit[1], hit[0]
        cols[canon] = Column(canon, j, factor, raw, declared)
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        found = ", ".join(c.strip() for c in cells)
        raise InputError(f"missing required column(s) {missing} (header read with delimiter "
                         f"{_DELIM_NAMES.get(delim, repr(delim))}: {found}); map other names with "
                         f"--columns NAME={missing[0]}", path, field=missing[0], line=line)
    return cols


