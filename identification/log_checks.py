"""The checks a log's arrays must pass: monotonic, regular sampling in a servo-hydraulic
range, pressures, positions, speeds and the command in physical ranges, and the unit slips
that would otherwise come back as a confident fit (positions in mm under a metre column,
pressures in bar under a pascal one, time in ms under seconds), each named with its fix."""

from __future__ import annotations

import math
import re

import numpy as np

from hydroarc_jax.errors import InputError
from hydroarc_jax.params import PlantParams

from . import units as U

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

_SUPPLY_KEY = re.compile(r"^(?:supply[_ ]pressure|p_supply|supply|p_s|ps)"
                         r"(?:\s*[_\[(]\s*([A-Za-z]+)\s*[\])]?)?$", re.IGNORECASE)
_QUANTITY = re.compile(r"^\s*([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)\s*([A-Za-zµ/]*)\s*$")
_PREFERRED = {"pressure": ("bar", "MPa", "kPa", "psi", "Pa"), "length": ("mm", "m", "cm"),
              "time": ("ms", "s", "us"), "voltage": ("V", "mV"), "velocity": ("mm/s", "m/s")}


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


def check_metadata(meta: dict, path, meta_lines: dict, opt):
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



# -- checks -------------------------------------------------------------------------------

def _where(log, i: int) -> dict:
    return {"line": int(log.lines[i])} if log.lines is not None else {}


def _at(log, i: int) -> str:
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


def check_values(log, cols: dict, params: PlantParams, opt):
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

