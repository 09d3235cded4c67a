"""The few units a log may be written in, and their factors to SI.

A unit is accepted where a log declares one: in brackets after a column name (``x[mm]``), in a
units row under the header (``s;mm;bar``), or in a column map (``--columns pos_mm=x[mm]``).
Each log column has one dimension; a unit of another dimension (``x[bar]``) is an error.
"""

from __future__ import annotations

PSI = 6894.757293168361  # Pa per psi (1 lbf/in^2)

#: Units per dimension, written as loggers write them, and their factor to SI.
DIMENSIONS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6},
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6},
    "velocity": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3},
    "pressure": {"Pa": 1.0, "kPa": 1e3, "mbar": 1e2, "bar": 1e5, "MPa": 1e6, "psi": PSI},
    "voltage": {"V": 1.0, "mV": 1e-3},
    "mass": {"kg": 1.0, "g": 1e-3},
    "force": {"N": 1.0, "kN": 1e3},
}
#: SI unit of each dimension (how errors and hints write it).
SI = {"time": "s", "length": "m", "velocity": "m/s", "pressure": "Pa", "voltage": "V",
      "mass": "kg", "force": "N"}
#: Dimension of each log column.
COLUMN_DIMENSION = {"t": "time", "x": "length", "xd": "length", "v": "velocity", "u": "voltage",
                    "p1": "pressure", "p2": "pressure", "ps": "pressure", "pr": "pressure"}

#: Units of the valve command that are not volts: their factor depends on the valve (the
#: command limit u_max, a current's full scale), so the loader resolves them per plant.
COMMAND_UNITS = {"%": "%", "ma": "mA"}

# Case-insensitive spellings (loggers write "BAR", "Mpa", "v"); the exact spelling wins, and
# no two units of one dimension differ only by case (mPa is not a unit anyone logs).
_FOLDED = {dim: {u.lower(): (u, f) for u, f in units.items()} for dim, units in DIMENSIONS.items()}


def normalise(unit: str) -> str:
    """``' [mm] '`` / ``'(mm)'`` -> ``'mm'``: strip blanks and one pair of brackets."""
    u = unit.strip()
    if len(u) >= 2 and (u[0], u[-1]) in (("[", "]"), ("(", ")"), ("{", "}")):
        u = u[1:-1].strip()
    return u


def lookup(dimension: str, unit: str) -> tuple[str, float] | None:
    """(canonical spelling, factor to SI) of ``unit`` in ``dimension``, or None if unknown."""
    u = normalise(unit)
    units = DIMENSIONS[dimension]
    if u in units:
        return u, units[u]
    return _FOLDED[dimension].get(u.lower())


def factor(column: str, unit: str) -> float:
    """Factor to SI of ``unit`` for a log column; KeyError if the unit is not known for it."""
    hit = lookup(COLUMN_DIMENSION[column], unit)
    if hit is None:
        raise KeyError(unit)
    return hit[1]


def valid(column: str) -> str:
    """The units a column accepts, for error messages."""
    extra = ", % (of u_max), mA (with its full scale)" if column == "u" else ""
    return ", ".join(DIMENSIONS[COLUMN_DIMENSION[column]]) + extra


def is_unit(text: str) -> bool:
    """Whether ``text`` is a unit of any dimension (to recognise a units row)."""
    u = normalise(text)
    return (any(lookup(dim, u) is not None for dim in DIMENSIONS) or u in ("-", "1", "")
            or u.lower() in COMMAND_UNITS)
