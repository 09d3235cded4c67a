"""Experiments (duty cycles) as data: the paper's (spec section 4) and a user's own.

The bundled experiments live in ``data/experiments.json``; a user's live in a file of the
same format, or in a CSV of the desired position over time. Wherever a command takes an
experiment's name (simulate, compare, tune --experiments, sweep, the acceptance spec's
scenarios), it takes one of these:

- a bundled name: ``slow-p2p``, ``fast-p2p``, ``sine``;
- ``FILE.json:NAME`` (an experiment of a user's experiments file), or ``FILE.json`` when
  the file holds exactly one;
- ``FILE.csv``: two columns, time (s) and desired position (m), a header line allowed;
  resampled at the controller's period by linear interpolation (the reference filter
  smooths it), held at its last value after its end.

An experiments file::

    {"format": "hydroarc.experiments", "version": 1, "experiments": [
      {"name": "press-cycle", "kind": "moves", "x0": 0.02, "t_start": 0.2,
       "moves": [{"to": 0.25, "v_max": 0.2, "a_max": 1.0, "dwell_s": 1.0},
                 {"to": 0.02, "v_max": 0.3, "a_max": 1.5, "dwell_s": 2.0}]},
      {"name": "lift", "kind": "p2p", "x0": 0.05, "x_end": 0.2, "v_max": 0.1,
       "a_max": 0.5, "duration": 3.0},
      {"name": "wave", "kind": "sine", "offset": 0.15, "amplitude": 0.05, "period": 2.0,
       "duration": 6.0}]}

``moves``: trapezoidal-velocity moves one after another, each followed by its dwell; the
duration is the sum (``duration`` may lengthen it). Each experiment also states its *hold
window* (:meth:`Experiment.hold_window`): the standstill over which the rollout measures
quietness (command std, pressure peak-to-peak, the oscillation detector; see
:mod:`hydroarc_jax.rollout`), from ``hold_settle_s`` (0.5 s) after the reference stops for
good to the end of the run (fast-p2p 1.567 .. 4 s, slow-p2p 3.2 .. 4 s; the sine never
stands still and has none). It follows from the moves; the rollout's default window
(computed from the reference itself, :func:`hydroarc_jax.rollout.default_hold_window`) is
the same.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .reference import trapezoid

EXPERIMENTS_FORMAT = "hydroarc.experiments"
BUNDLED_FILE = "experiments.json"
KINDS = ("p2p", "sine", "moves", "samples")


def _move_time(dist: float, v_max: float, a_max: float) -> float:
    """Duration of a trapezoidal (or triangular) move over ``dist``."""
    t_acc = v_max / a_max
    if a_max * t_acc**2 > dist:
        return 2.0 * (dist / a_max) ** 0.5
    return 2.0 * t_acc + (dist - a_max * t_acc**2) / v_max


@dataclass(frozen=True)
class Experiment:
    """A desired trajectory xLd(t), its duration and the start position.

    ``kind``: ``p2p`` (one trapezoidal move x0 -> x_end from ``t_start``), ``sine``
    (``offset + amplitude sin(2 pi t / period)``), ``moves`` (``moves``: a tuple of (to,
    v_max, a_max, dwell_s) from ``t_start``), ``samples`` (``samples``: (t, x) tuples).
    """

    name: str
    duration: float
    x0: float
    kind: str
    v_max: float = 0.0
    a_max: float = 0.0
    x_end: float = 0.0
    t_start: float = 0.2
    paper_payloads_kg: tuple = ()
    paper_result: str = ""
    hold_settle_s: float = 0.5  # the hold window starts this long after the move ends
    offset: float = 0.0
    amplitude: float = 0.0
    period: float = 0.0
    moves: tuple = ()
    samples: tuple = ()
    source: str = ""  # where a user's experiment came from

    def move_end(self) -> float | None:
        """Time (s) at which the reference stops for good (None: it never does)."""
        if self.kind == "p2p":
            return self.t_start + _move_time(abs(self.x_end - self.x0), self.v_max, self.a_max)
        if self.kind == "moves":
            t, x = self.t_start, self.x0
            for to, v, a, dwell in self.moves:
                t += _move_time(abs(to - x), v, a)
                x = to
                end = t
                t += dwell
            return end
        if self.kind == "samples":
            t = np.array([s[0] for s in self.samples])
            x = np.array([s[1] for s in self.samples])
            moving = np.nonzero(np.abs(np.diff(x)) > 0.0)[0]
            return float(t[moving[-1] + 1]) if moving.size else float(t[0])
        return None

    def hold_window(self, duration: float | None = None, Ts: float = 1e-3):
        """(t_start, t_end) of the standstill after the move within ``duration`` (None: the
        full length), or None when there is none (the sine; a horizon that ends first)."""
        end = self.move_end()
        t_end = int(round((duration if duration is not None else self.duration) / Ts)) * Ts
        if end is None or end + self.hold_settle_s >= t_end:
            return None
        return (end + self.hold_settle_s, t_end)

    def x_ref(self, Ts: float = 1e-3, duration: float | None = None) -> np.ndarray:
        """xLd at the samples k Ts, k = 0 .. N-1 (N = duration / Ts)."""
        n = int(round((duration if duration is not None else self.duration) / Ts))
        t = np.arange(n) * Ts
        if self.kind == "p2p":
            return trapezoid(t, self.x0, self.x_end, self.v_max, self.a_max, self.t_start)
        if self.kind == "sine":
            return self.offset + self.amplitude * np.sin(2.0 * np.pi * t / self.period)
        if self.kind == "moves":
            x = np.full(n, self.x0)
            t0, here = self.t_start, self.x0
            for to, v, a, dwell in self.moves:
                # each move adds its displacement from its own start time on
                x = x + (trapezoid(t, here, to, v, a, t0) - here)
                t0 += _move_time(abs(to - here), v, a) + dwell
                here = to
            return x
        ts = np.array([s[0] for s in self.samples])
        xs = np.array([s[1] for s in self.samples])
        return np.interp(t, ts, xs)


def _error(msg, path, field=None):
    from .errors import InputError

    return InputError(msg, path, field)


def _num(d: dict, key: str, path, where: str, positive=False, default=None) -> float:
    if key not in d:
        if default is not None:
            return float(default)
        raise _error("missing", path, f"{where}.{key}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _error(f"expected a finite number, got {v!r}", path, f"{where}.{key}")
    if positive and not v > 0:
        raise _error(f"must be > 0, got {v!r}", path, f"{where}.{key}")
    return float(v)


_KEYS = {"p2p": {"x0", "x_end", "v_max", "a_max", "duration", "t_start", "hold_settle_s"},
         "sine": {"offset", "amplitude", "period", "duration", "x0", "hold_settle_s"},
         "moves": {"x0", "moves", "t_start", "duration", "hold_settle_s"},
         "samples": {"csv", "hold_settle_s"}}
_COMMON = {"name", "kind", "paper_payloads_kg", "paper_result", "_doc"}


def experiment_from_dict(d: dict, path="<dict>", index: int = 0) -> Experiment:
    """Validate one experiment of an experiments document (InputError naming the field)."""
    where = f"experiments[{index}]"
    if not isinstance(d, dict):
        raise _error("expected an object", path, where)
    kind = d.get("kind")
    if kind not in KINDS:
        raise _error(f"unknown kind {kind!r}; valid: {', '.join(KINDS)}", path, f"{where}.kind")
    name = d.get("name")
    if not isinstance(name, str) or not name or ":" in name or "," in name:
        raise _error("needs a name (no ':' or ',')", path, f"{where}.name")
    unknown = sorted(set(d) - _KEYS[kind] - _COMMON)
    if unknown:
        raise _error(f"unknown key(s) {unknown} for kind {kind!r}", path, f"{where}.{unknown[0]}")
    common = dict(name=name, kind=kind,
                  paper_payloads_kg=tuple(float(v) for v in d.get("paper_payloads_kg", ())),
                  paper_result=str(d.get("paper_result", "")),
                  hold_settle_s=_num(d, "hold_settle_s", path, where, default=0.5),
                  source=str(path))
    if kind == "p2p":
        v, a = (_num(d, k, path, where, positive=True) for k in ("v_max", "a_max"))
        x0, x1 = _num(d, "x0", path, where), _num(d, "x_end", path, where)
        t0 = _num(d, "t_start", path, where, default=0.2)
        duration = _num(d, "duration", path, where, positive=True)
        need = t0 + _move_time(abs(x1 - x0), v, a)
        if duration < need:
            raise _error(f"is shorter than the move ({need:g} s)", path, f"{where}.duration")
        return Experiment(duration=duration, x0=x0, v_max=v, a_max=a, x_end=x1, t_start=t0,
                          **common)
    if kind == "sine":
        off, amp = _num(d, "offset", path, where), _num(d, "amplitude", path, where)
        return Experiment(duration=_num(d, "duration", path, where, positive=True),
                          x0=_num(d, "x0", path, where, default=off), offset=off,
                          amplitude=amp, period=_num(d, "period", path, where, positive=True),
                          **common)
    if kind == "moves":
        moves = d.get("moves")
        if not isinstance(moves, list) or not moves:
            raise _error("expected a non-empty list of moves", path, f"{where}.moves")
        rows = []
        for i, m in enumerate(moves):
            w = f"{where}.moves[{i}]"
            if not isinstance(m, dict) or set(m) - {"to", "v_max", "a_max", "dwell_s", "_doc"}:
                raise _error("a move is {\"to\": m, \"v_max\": m/s, \"a_max\": m/s^2, "
                             "\"dwell_s\": s}", path, w)
            rows.append((_num(m, "to", path, w), _num(m, "v_max", path, w, positive=True),
                         _num(m, "a_max", path, w, positive=True),
                         _num(m, "dwell_s", path, w, default=0.0)))
            if rows[-1][3] < 0:
                raise _error("must be >= 0", path, f"{w}.dwell_s")
        x0 = _num(d, "x0", path, where)
        t0 = _num(d, "t_start", path, where, default=0.2)
        total, here = t0, x0
        for to, v, a, dwell in rows:
            total += _move_time(abs(to - here), v, a) + dwell
            here = to
        duration = _num(d, "duration", path, where, positive=True, default=total)
        if duration < total - 1e-12:
            raise _error(f"is shorter than the moves and dwells ({total:g} s)", path,
                         f"{where}.duration")
        return Experiment(duration=duration, x0=x0, t_start=t0, moves=tuple(rows), **common)
    csv = d.get("csv")
    if not isinstance(csv, str):
        raise _error("expected the path of a CSV (time s, position m)", path, f"{where}.csv")
    csv_path = Path(csv) if Path(csv).is_absolute() else Path(path).parent / csv
    exp = experiment_from_csv(csv_path)
    return Experiment(**{**exp.__dict__, **common, "kind": "samples"})


def experiment_from_csv(path) -> Experiment:
    """An experiment from a CSV of the desired position over time (see the module note)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise _error(f"cannot read the file ({e})", path) from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        try:
            t, x = float(parts[0]), float(parts[1])
        except (ValueError, IndexError):
            if not rows:
                continue  # a header line
            raise _error(f"line {n}: expected two numbers (time s, position m), got {line!r}",
                         path) from None
        if not (math.isfinite(t) and math.isfinite(x)):
            raise _error(f"line {n}: not finite", path)
        if rows and t <= rows[-1][0]:
            raise _error(f"line {n}: the times must increase", path)
        rows.append((t, x))
    if len(rows) < 2:
        raise _error("needs at least two samples (time s, position m)", path)
    if rows[0][0] != 0.0:
        raise _error("the first sample must be at t = 0", path)
    return Experiment(name=str(path), duration=rows[-1][0], x0=rows[0][1], kind="samples",
                      samples=tuple(rows), source=str(path))


def load_experiments(path) -> dict:
    """{name: Experiment} of an experiments file (InputError naming the file and field)."""
    from .jsonfiles import read_json

    path = Path(path)
    doc = read_json(path, "experiments file")
    if doc.get("format", EXPERIMENTS_FORMAT) != EXPERIMENTS_FORMAT:
        raise _error(f"not an experiments file (format {doc.get('format')!r})", path, "format")
    items = doc.get("experiments")
    if not isinstance(items, list) or not items:
        raise _error("expected a non-empty list", path, "experiments")
    out = {}
    for i, d in enumerate(items):
        e = experiment_from_dict(d, path, i)
        if e.name in out:
            raise _error(f"duplicate name {e.name!r}", path, f"experiments[{i}].name")
        out[e.name] = e
    return out


@functools.lru_cache(maxsize=1)
def bundled() -> dict:
    """The bundled experiments (``data/experiments.json``), in the file's order."""
    from .jsonfiles import data_path

    return load_experiments(data_path(BUNDLED_FILE))


#: The bundled experiments' names, in the file's order (the paper's).
EXPERIMENT_NAMES = ("slow-p2p", "fast-p2p", "sine")


def __getattr__(name):  # EXPERIMENTS: the bundled ones, read on first use
    if name == "EXPERIMENTS":
        return bundled()
    raise AttributeError(name)


@functools.lru_cache(maxsize=64)
def _user(name: str, mtime: float) -> Experiment:
    if name.lower().endswith(".csv"):
        return experiment_from_csv(name)
    file, _, which = name.partition(":") if ".json:" in name else (name, "", "")
    exps = load_experiments(file)
    if not which:
        if len(exps) != 1:
            raise _error(f"holds {len(exps)} experiments; name one as {file}:NAME (one of "
                         f"{', '.join(exps)})", file)
        which = next(iter(exps))
    if which not in exps:
        raise _error(f"no experiment {which!r}; it holds {', '.join(exps)}", file)
    e = exps[which]
    return Experiment(**{**e.__dict__, "name": name})


def get_experiment(name: str) -> Experiment:
    """The experiment ``name`` names: a bundled one, ``FILE.json[:NAME]`` or ``FILE.csv``
    (ValueError naming the valid ones when it is none of them; InputError for a bad file)."""
    exps = bundled()
    if name in exps:
        return exps[name]
    file = name.split(".json:")[0] + ".json" if ".json:" in name else name
    if file.lower().endswith((".json", ".csv")):
        p = Path(file)
        if not p.is_file():
            raise _error("no such experiments file", file)
        return _user(name, p.stat().st_mtime)
    raise ValueError(f"unknown experiment {name!r}; valid: {', '.join(exps)}, FILE.json[:NAME] "
                     "(an experiments file) or FILE.csv (time s, position m)")


def is_experiment(name: str) -> bool:
    """Whether ``name`` names an experiment (a bad user file raises its InputError)."""
    try:
        get_experiment(name)
    except ValueError as e:
        if type(e).__name__ == "InputError":
            raise
        return False
    return True


def experiment_order(name: str) -> tuple:
    """Sort key: the bundled experiments in their order, then a user's by name."""
    return (EXPERIMENT_NAMES.index(name), "") if name in EXPERIMENT_NAMES else (len(EXPERIMENT_NAMES), name)
