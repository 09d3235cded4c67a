"""What a set of logs can and cannot tell: duplicate logs, unique log ids, dead or flat
channels, a rod that never moves, and the speeds and directions behind the friction terms.

A fit on such logs still runs and still returns numbers; these checks make the verdict say
that it is guessing, and which channel or which missing run is the cause.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from hydroarc_jax.params import PlantParams

from .logs import Log

#: A chamber pressure whose 1-99 % spread over a run is below this (Pa) while the command
#: moves the rod is a dead or disconnected sensor: a moving valve-controlled cylinder's
#: chambers swing by many bar between acceleration, constant speed and deceleration (10-60
#: bar in the bundled runs), and a live sensor's noise alone (0.3 bar std) spans 1.4 bar.
FLAT_PRESSURE_PA = 2.0e5
#: A position whose 1-99 % spread is below this (m) while the command moves the rod: the rod
#: never moved (blocked, or a dead position sensor). At the slowest useful test speed
#: (10 mm/s for a second) the rod travels 10 mm; a standing rod's sensor noise (0.3 mm std)
#: spans 1.4 mm.
FLAT_POSITION_M = 3.0e-3
#: The command "moves the rod" when |u| exceeds this share of u_max on this share of the
#: samples (the loader's unit checks use the same definition).
U_MOVING_FRACTION = 0.02
MOVING_FRACTION = 0.05
#: Two steady speeds closer than this relative difference are one speed level: viscous and
#: Coulomb friction are told apart only by speeds that differ.
SPEED_LEVEL_REL = 0.2


def content_hash(log: Log) -> str:
    """sha256 of the log's samples (t, x, p1, p2, u in SI): equal for the same run read from
    two files, whatever their names, delimiters or units."""
    h = hashlib.sha256()
    for a in (log.t, log.x, log.p1, log.p2, log.u):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def drop_duplicates(logs: list[Log]) -> tuple[list[Log], list[str]]:
    """The logs with every repeat of an earlier log's samples left out, and one note per
    repeat. Counting a run twice would halve its weight's variance without adding data (the
    standard errors shrink by sqrt 2 for nothing)."""
    seen: dict[str, Log] = {}
    keep, notes = [], []
    for lg in logs:
        key = content_hash(lg)
        if key in seen:
            notes.append(f"{lg.path} holds the same samples as {seen[key].path}: dropped (a run "
                         f"counted twice would shrink the standard errors without adding data)")
            continue
        seen[key] = lg
        keep.append(lg)
    return keep, notes


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".gz", ".csv", ".tsv", ".txt", ".parquet"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    return name


def assign_ids(logs: list[Log]) -> None:
    """Give each log a unique id (``Log.name``): its file stem where that is unique, else the
    stem with as many parent folders as tell it apart (``run_a/ext_v010``), numbered as a
    last resort. Every per-log result (fit metrics, residual checks, figures) is keyed by it."""
    paths = [Path(lg.path).resolve() if Path(lg.path).exists() else Path(lg.path) for lg in logs]
    depth = [0] * len(logs)

    def ident(i):
        parents = paths[i].parent.parts
        up = list(parents[len(parents) - depth[i]:]) if depth[i] else []
        return "/".join(up + [_stem(paths[i])])

    ids = [ident(i) for i in range(len(logs))]
    while True:
        clash = {x for x in ids if ids.count(x) > 1}
        if not clash:
            break
        grew = False
        for i, x in enumerate(ids):
            if x in clash and depth[i] < len(paths[i].parent.parts):
                depth[i] += 1
                grew = True
        if not grew:
            ids = [f"{x}#{k + 1}" if x in clash else x for k, x in enumerate(ids)]
            break
        ids = [ident(i) for i in range(len(logs))]
    for lg, x in zip(logs, ids):
        lg.log_id = x


def _spread(a: np.ndarray) -> float:
    lo, hi = np.percentile(a, [1.0, 99.0])
    return float(hi - lo)


def channel_reasons(logs: list[Log], params: PlantParams) -> list[tuple[str, str]]:
    """(level, sentence) for each dead or flat channel and each log whose command never moves
    the rod. A dead pressure or position channel fails the verdict: the flow gain of that
    chamber and the friction force balance rest on it."""
    out = []
    idle = []
    thr = U_MOVING_FRACTION * float(params.u_max)
    for lg in logs:
        moving = np.count_nonzero(np.abs(lg.u) > thr) >= MOVING_FRACTION * lg.u.size
        if np.ptp(lg.u) == 0.0:
            out.append(("failed", f"{lg.name}: the command u is constant ({lg.u[0]:.4g} V in every "
                                  f"sample): a logger channel that is not connected"))
            continue
        if not moving:
            idle.append(lg.name)
            continue
        for c, limit, unit, scale, rests in (
                ("x", FLAT_POSITION_M, "mm", 1e3, "every parameter (the rod's motion)"),
                ("p1", FLAT_PRESSURE_PA, "bar", 1e-5, "kq1 and the friction force balance"),
                ("p2", FLAT_PRESSURE_PA, "bar", 1e-5, "kq2 and the friction force balance")):
            a = getattr(lg, c)
            if np.ptp(a) == 0.0:
                out.append(("failed", f"{lg.name}: channel {c} is dead (constant {a[0] * scale:.4g} "
                                      f"{unit} in every sample) while the command moves the rod; "
                                      f"{rests} would be guessed: check the sensor and its wiring"))
                continue
            s = _spread(a)
            if s < limit:
                what = ("the rod never moves" if c == "x" else "the pressure is flat")
                out.append(("failed", f"{lg.name}: channel {c} is flat ({what}: 1-99 % spread "
                                      f"{s * scale:.3g} {unit}, below {limit * scale:g} {unit}) "
                                      f"while the command moves the rod; {rests} would be guessed: "
                                      f"a dead or disconnected sensor, or a blocked rod"))
    if idle and len(idle) == len(logs):
        out.append(("failed", f"the command never moves the rod in any log (|u| above "
                              f"{thr:.3g} V on fewer than {MOVING_FRACTION:.0%} of the samples): "
                              f"nothing here to identify"))
    elif idle:
        out.append(("warning", f"the command never moves the rod in {', '.join(idle)}: these "
                               f"logs carry nothing on the flow gains and the friction"))
    return out


def speed_levels(v) -> list[float]:
    """Distinct speed magnitudes among steady speeds ``v`` (m/s): sorted |v|, merged where
    neighbours are within :data:`SPEED_LEVEL_REL` of each other."""
    mags = sorted(abs(float(x)) for x in v)
    levels: list[float] = []
    for m in mags:
        if levels and m <= levels[-1] * (1.0 + SPEED_LEVEL_REL):
            continue
        levels.append(m)
    return levels
