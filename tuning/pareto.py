"""A Pareto front of tracking error against valve activity: K tunings, one batch.

An engineer asks "how much tracking per unit of valve activity". :func:`pareto_front` runs K
CMA-ES searches in lock step (:func:`tuning.cma_search.cma_search`), each with the same
problem but its own limit on one constraint kind (``chatter``: the du_rms ratio to the
initial gains; or ``hold_u_std``: the standstill command std), every generation's K x
popsize gain sets evaluated as one vmapped, device-sharded batch. Each search's best point
is then validated held out (the acceptance gate, :func:`tuning.tune.validate_gains`) and
placed by its *held-out* numbers:

- tracking: the mean settled max error of the tuning experiments (mm), and of each one;
- valve activity: the mean du_rms over the tuning experiments, relative to the initial
  gains' (1.0 = as much chatter as the initial gains).

The frontier is the set of validated points no other validated point beats on both axes.
:func:`pick` chooses one point by a stated rule (:data:`RULES`), and
:func:`write_pareto_outputs` writes the table, the figure, every point's gains and
validation, and (with a rule) ``gains.json`` of the chosen point.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

import hydroarc_jax
from hydroarc_jax import gains_files, jsonfiles, plant_files

from .cma_search import cma_search, coordinate_stds
from .config import (CheckpointConfig, OptimiserConfig, ScenarioConfig, ValidationConfig)
from .constraints import Limits, violation
from .gain_space import GainSpace
from .problem import TuningProblem

PARETO_FILE = "pareto.json"
PARETO_FORMAT = "hydroarc.pareto"
#: Which limit a front varies, and the Limits field it sets.
SWEEPS = {"chatter": "chatter_ratio", "hold_u_std": "hold_u_std_V"}
DEFAULT_SWEEP = ("chatter", (0.8, 0.9, 1.0, 1.05, 1.2))
RULES = ("min-error", "min-chatter", "knee", "chatter<=R", "error<=MM")


@dataclass
class ParetoPoint:
    index: int
    sweep: str
    limit: float
    tuned: dict
    gains: object
    train_objective: float
    train_violation: float
    validated: bool
    error_mm: float  # held-out mean settled max error over the tuning experiments
    chatter_ratio: float  # held-out mean du_rms / the initial gains'
    per_experiment: dict  # {experiment: {max_error_mm, du_rms_V, ...}}
    validation: object = None
    on_front: bool = False

    def row(self) -> dict:
        return {"index": self.index, "sweep": self.sweep, "limit": self.limit,
                "validated": self.validated, "on_front": self.on_front,
                "error_mm": self.error_mm, "chatter_ratio": self.chatter_ratio,
                "train_objective": self.train_objective,
                "train_violation": self.train_violation, **self.tuned,
                **{f"{e}_max_error_mm": v["max_error_mm"] for e, v in self.per_experiment.items()},
                **{f"{e}_du_rms_V": v["du_rms_V"] for e, v in self.per_experiment.items()}}


@dataclass
class ParetoResult:
    controller: str
    points: list
    initial_gains: object
    initial: dict  # {error_mm, chatter_ratio (1.0), per_experiment}
    history: list
    provenance: dict
    wall_s: float = float("nan")

    def front(self) -> list:
        return [p for p in self.points if p.on_front]


def _axes(report, experiments) -> tuple:
    """(error mm, chatter ratio, per experiment, initial error mm, initial per experiment)
    from a ValidationReport's per-experiment summaries."""
    t, i = report.tuned, report.initial
    key = "mean_max_error_settled_m" if "mean_max_error_settled_m" in next(iter(t.values())) \
        else "mean_max_error_m"
    per_t = {e: {"max_error_mm": t[e][key] * 1e3, "du_rms_V": t[e]["mean_du_rms_V"],
                 "rms_error_mm": t[e].get("mean_rms_error_settled_m",
                                          t[e]["mean_rms_error_m"]) * 1e3} for e in experiments}
    per_i = {e: {"max_error_mm": i[e][key] * 1e3, "du_rms_V": i[e]["mean_du_rms_V"],
                 "rms_error_mm": i[e].get("mean_rms_error_settled_m",
                                          i[e]["mean_rms_error_m"]) * 1e3} for e in experiments}
    err = float(np.mean([per_t[e]["max_error_mm"] for e in experiments]))
    err_i = float(np.mean([per_i[e]["max_error_mm"] for e in experiments]))
    ratio = float(np.mean([per_t[e]["du_rms_V"] / per_i[e]["du_rms_V"] for e in experiments]))
    return err, ratio, per_t, err_i, per_i


def mark_front(points: Sequence[ParetoPoint]) -> None:
    """Set ``on_front`` for the validated points no other validated point dominates (lower
    or equal on both axes, lower on one)."""
    ok = [p for p in points if p.validated]
    for p in points:
        p.on_front = p.validated and not any(
            (q.error_mm <= p.error_mm and q.chatter_ratio <= p.chatter_ratio)
            and (q.error_mm < p.error_mm or q.chatter_ratio < p.chatter_ratio) for q in ok)


def pareto_front(controller: str = "arc1", params=None, init_gains=None,
                 scenarios: ScenarioConfig = ScenarioConfig(),
                 optimiser: OptimiserConfig = OptimiserConfig(),
                 sweep: tuple = DEFAULT_SWEEP,
                 checkpoint: CheckpointConfig = CheckpointConfig(),
                 validation: ValidationConfig = ValidationConfig(), *, devices=None,
                 progress: bool = True, callback: Callable | None = None) -> ParetoResult:
    """K = len(sweep[1]) CMA-ES tunings, search k with ``Limits.<field> = sweep[1][k]``
    (``sweep[0]`` in :data:`SWEEPS`); every point validated held out. The other settings
    are :func:`tuning.tune.run_tuning`'s. The K searches are CMA-ES searches sharing one
    population batch: ``optimiser.method`` must be ``"cma"`` (ValueError otherwise: a record
    of another method would not be what ran)."""
    from .tune import (CHECKPOINT_FILE, Checkpointer, _fingerprint, reference_gains,
                       truth_config, validate_gains)

    t0 = time.perf_counter()
    if optimiser.method != "cma":
        raise ValueError(f"a Pareto front runs CMA-ES searches; method {optimiser.method!r} "
                         "cannot be combined with it (use method 'cma')")
    kind, values = sweep[0], tuple(float(v) for v in sweep[1])
    if kind not in SWEEPS:
        raise ValueError(f"unknown Pareto sweep {kind!r}; valid: {', '.join(SWEEPS)}")
    if len(values) < 2:
        raise ValueError("a Pareto front needs at least 2 limit values")
    config = truth_config(params)  # the params file's model block (valve order)
    params, params_file, params_sha = plant_files.resolve_params(params)
    init_gains, init_source = gains_files.resolve_gains(init_gains, controller)
    opt = optimiser
    space = GainSpace.create(controller, init_gains, opt.tuned, opt.bounds_dict)
    # the problem's structure must have the swept constraint switched on
    base_limits = opt.limits
    if getattr(base_limits, SWEEPS[kind]) is None:
        base_limits = dataclasses.replace(base_limits, **{SWEEPS[kind]: values[0]})
    reference, _, _ = reference_gains(validation, controller, space.base)
    ref_for_limits = None if validation.reference_gains is None else reference
    problem = TuningProblem.create(controller, params, space, scenarios, opt.weights,
                                   opt.objective, base_limits, config=config, devices=devices,
                                   block=opt.popsize * len(values), reference=ref_for_limits)
    limits_k = [dataclasses.replace(base_limits, **{SWEEPS[kind]: v}) for v in values]
    scale_rows = np.stack([problem.scales_for(lim) for lim in limits_k])
    settings = {"controller": controller, "params_sha256": params_sha,
                "init_gains": gains_files.gains_document(controller, space.base)["gains"],
                "scenarios": scenarios.to_dict(), "optimiser": opt.to_dict(),
                "sweep": [kind, list(values)], "iterations": opt.iterations,
                "checkpoint_every": checkpoint.every, "pareto": True}
    ck = None
    if checkpoint.out_dir is not None:
        ck = Checkpointer(Path(checkpoint.out_dir) / CHECKPOINT_FILE, _fingerprint(settings),
                          settings, checkpoint.resume)
    lo, hi = space.log_bounds()
    res = cma_search(problem.evaluate, space.initial_theta(), lo, hi,
                     generations=opt.iterations, popsize=opt.popsize, sigma0=opt.sigma0,
                     seed=opt.seed, scale_rows=scale_rows, checkpoint=ck,
                     stds=coordinate_stds(lo, hi) if opt.scaled_steps else None,
                     checkpoint_every=checkpoint.every, progress=progress,
                     desc=f"pareto {controller} (K={len(values)})", callback=callback,
                     describe=space.values)
    points = []
    initial = None
    exps = list(scenarios.experiments)
    for k, (v, th) in enumerate(zip(values, res.best_theta)):
        gains = space.gains_numpy(th)
        rep = None
        if validation.enabled:
            val = validation if validation.experiments is not None else \
                dataclasses.replace(validation, experiments=tuple(exps))
            rep = validate_gains(controller, gains, reference, params, val, opt.weights,
                                 opt.objective, problem.sensor_params, scenarios.Ts, config)
            err, ratio, per, err_i, per_i = _axes(rep, exps)
            if initial is None:
                initial = {"error_mm": err_i, "chatter_ratio": 1.0, "per_experiment": per_i}
        else:
            err, ratio, per = float("nan"), float("nan"), {}
        points.append(ParetoPoint(k, kind, v, space.values(th), gains, float(res.best_f[k]),
                                  float(res.best_v[k]), bool(rep is not None and rep.validated),
                                  err, ratio, per, rep))
    mark_front(points)
    wall = time.perf_counter() - t0
    prov = {"params_file": params_file, "params_sha256": params_sha,
            "initial_gains": init_source, "scenarios": scenarios.to_dict(),
            "optimiser": opt.to_dict(), "sweep": {"kind": kind, "values": list(values)},
            "problem": problem.describe(), "generations": opt.iterations,
            "evaluations": res.evaluations, "devices": problem.n_devices, "wall_s": wall,
            "version": hydroarc_jax.__version__,
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "method": f"{len(values)} pycma CMA-ES searches in one vmapped batch "
                      "(hydroarc tune --pareto)"}
    return ParetoResult(controller, points, space.base, initial or {}, res.history, prov, wall)


# -- picking a point -------------------------------------------------------------------------

def pick(result: ParetoResult, rule: str) -> ParetoPoint:
    """The point chosen by ``rule`` among the *validated* points:

    - ``min-error``: the lowest held-out tracking error;
    - ``min-chatter``: the lowest valve activity;
    - ``knee``: the frontier point farthest from the straight line between the frontier's
      two ends (axes normalised by their span; the lowest error with a single point);
    - ``chatter<=R``: the lowest error among points with chatter ratio <= R;
    - ``error<=MM``: the lowest chatter among points with error <= MM millimetres.

    Raises ValueError for an unknown rule or when no validated point satisfies it."""
    rule = rule.strip().lower()
    ok = [p for p in result.points if p.validated]
    if not ok:
        raise ValueError("no point of the front passed the acceptance gate")
    m = re.fullmatch(r"(chatter|error)\s*<=\s*([0-9.eE+-]+)", rule)
    if rule == "min-error":
        return min(ok, key=lambda p: (p.error_mm, p.chatter_ratio))
    if rule == "min-chatter":
        return min(ok, key=lambda p: (p.chatter_ratio, p.error_mm))
    if rule == "knee":
        front = sorted([p for p in ok if p.on_front] or ok, key=lambda p: p.chatter_ratio)
        if len(front) <= 2:
            return min(front, key=lambda p: p.error_mm)
        x = np.array([p.chatter_ratio for p in front])
        y = np.array([p.error_mm for p in front])
        xs = (x - x.min()) / max(np.ptp(x), 1e-12)
        ys = (y - y.min()) / max(np.ptp(y), 1e-12)
        a, b = np.array([xs[0], ys[0]]), np.array([xs[-1], ys[-1]])
        d = np.abs(np.cross(b - a, np.stack([xs, ys], 1) - a)) / max(np.linalg.norm(b - a), 1e-12)
        return front[int(np.argmax(d))]
    if m:
        what, bound = m.group(1), float(m.group(2))
        if what == "chatter":
            cand = [p for p in ok if p.chatter_ratio <= bound]
            if not cand:
                raise ValueError(f"no validated point has chatter ratio <= {bound:g}")
            return min(cand, key=lambda p: p.error_mm)
        cand = [p for p in ok if p.error_mm <= bound]
        if not cand:
            raise ValueError(f"no validated point has error <= {bound:g} mm")
        return min(cand, key=lambda p: p.chatter_ratio)
    raise ValueError(f"unknown pick rule {rule!r}; valid: {', '.join(RULES)}")


def check_rule(rule: str) -> None:
    """ValueError for a rule :func:`pick` would not understand (checked before a run)."""
    rule = rule.strip().lower()
    if rule in ("min-error", "min-chatter", "knee"):
        return
    m = re.fullmatch(r"(chatter|error)\s*<=\s*([0-9.eE+-]+)", rule)
    if m:
        try:
            float(m.group(2))
            return
        except ValueError:
            pass
    raise ValueError(f"unknown pick rule {rule!r}; valid: {', '.join(RULES)}")


# -- outputs ---------------------------------------------------------------------------------

def pareto_markdown(result: ParetoResult, picked: ParetoPoint | None = None) -> str:
    ini = result.initial
    exps = list(next((p.per_experiment for p in result.points if p.per_experiment), {}))
    lines = ["# Pareto front: tracking error against valve activity", "",
             f"{len(result.points)} CMA-ES searches ({result.provenance['generations']} "
             f"generations, one vmapped batch), each with its own {result.points[0].sweep} "
             "limit; every point validated held out (acceptance gate). Error: held-out mean "
             "settled max error over " + ", ".join(exps) + "; chatter: held-out mean du_rms "
             "relative to the initial gains.", "",
             "| point | limit | validated | front | error (mm) | chatter ratio | "
             + " | ".join(f"{e} max err (mm)" for e in exps) + " | gains |",
             "|---|---|---|---|---|---|" + "---|" * len(exps) + "---|"]
    if ini:
        lines.append("| initial | - | - | - | %.3f | 1.00 | " % ini["error_mm"]
                     + " | ".join("%.3f" % ini["per_experiment"][e]["max_error_mm"] for e in exps)
                     + " | - |")
    for p in result.points:
        mark = " **picked**" if picked is not None and p.index == picked.index else ""
        lines.append(f"| {p.index}{mark} | {p.limit:g} | {'yes' if p.validated else 'no'} | "
                     f"{'yes' if p.on_front else ''} | {p.error_mm:.3f} | {p.chatter_ratio:.3f} | "
                     + " | ".join(f"{p.per_experiment[e]['max_error_mm']:.3f}" for e in exps
                                  if e in p.per_experiment)
                     + " | " + ", ".join(f"{k} {v:.4g}" for k, v in p.tuned.items()) + " |")
    for p in result.points:
        if p.validation is not None and not p.validated:
            lines += ["", f"Point {p.index} failed: " + "; ".join(p.validation.reasons[:4])]
    return "\n".join(lines) + "\n"


def pareto_figure_png(result: ParetoResult, picked: ParetoPoint | None = None) -> bytes:
    from .plots import pareto_figure_png as fig

    return fig(result, picked)


def _point_doc(p: ParetoPoint) -> dict:
    return {**p.row(), "per_experiment": p.per_experiment}


def write_pareto_outputs(result: ParetoResult, out_dir, rule: str | None = None,
                         plot: bool = True) -> dict:
    """``pareto.json`` (every point), ``pareto.csv``, ``pareto.md``, ``pareto.png``,
    ``points/<k>/gains.json`` + ``validation.json``; with ``rule``, ``gains.json`` of the
    picked point (ValueError, after writing the rest, when no point satisfies the rule)."""
    out = Path(out_dir)
    paths = {}
    for p in result.points:
        d = out / "points" / str(p.index)
        val = p.validation.to_dict() if p.validation is not None else None
        if val is not None:
            jsonfiles.write_atomic(d / "validation.json", jsonfiles.dumps(val))
        gains_files.save_gains(d / "gains.json", result.controller, p.gains,
                               provenance={**result.provenance, "pareto_point": _point_doc(p)},
                               validated=p.validated, validation=val)
    rows = [p.row() for p in result.points]
    cols = list(rows[0])
    csv = ",".join(cols) + "\n" + "\n".join(
        ",".join(str(r.get(c, "")) if not isinstance(r.get(c), float) else repr(r[c])
                 for c in cols) for r in rows) + "\n"
    paths["csv"] = out / "pareto.csv"
    jsonfiles.write_atomic(paths["csv"], csv)
    picked = None
    err = None
    if rule is not None:
        try:
            picked = pick(result, rule)
        except ValueError as e:
            err = e
    paths["md"] = out / "pareto.md"
    jsonfiles.write_atomic(paths["md"], pareto_markdown(result, picked))
    if plot:
        paths["png"] = out / "pareto.png"
        jsonfiles.write_atomic(paths["png"], pareto_figure_png(result, picked))
    doc = {"format": PARETO_FORMAT, "version": 1, "controller": result.controller,
           "initial": result.initial, "points": [_point_doc(p) for p in result.points],
           "provenance": result.provenance,
           "picked": None if picked is None else {"rule": rule, "index": picked.index}}
    paths["json"] = out / PARETO_FILE
    jsonfiles.write_atomic(paths["json"], jsonfiles.dumps(doc))
    if picked is not None:
        src = out / "points" / str(picked.index) / "gains.json"
        paths["gains"] = out / "gains.json"
        jsonfiles.write_atomic(paths["gains"], src.read_text())
    if err is not None:
        raise err
    return paths


def pick_from_dir(out_dir, rule: str) -> tuple:
    """Re-pick on a finished front: read ``out_dir/pareto.json``, choose by ``rule``, write
    ``out_dir/gains.json`` (a copy of that point's). Returns (index, path)."""
    out = Path(out_dir)
    doc = json.loads((out / PARETO_FILE).read_text())
    pts = []
    for d in doc["points"]:
        pts.append(ParetoPoint(d["index"], d["sweep"], d["limit"], {}, None,
                               d["train_objective"], d["train_violation"], d["validated"],
                               d["error_mm"], d["chatter_ratio"], d.get("per_experiment", {}),
                               on_front=d["on_front"]))
    res = ParetoResult(doc["controller"], pts, None, doc.get("initial", {}), [],
                       doc.get("provenance", {}))
    p = pick(res, rule)
    target = out / "gains.json"
    jsonfiles.write_atomic(target, (out / "points" / str(p.index) / "gains.json").read_text())
    doc["picked"] = {"rule": rule, "index": p.index}
    jsonfiles.write_atomic(out / PARETO_FILE, jsonfiles.dumps(doc))
    return p.index, target


__all__ = ["pareto_front", "pick", "check_rule", "pick_from_dir", "write_pareto_outputs",
           "mark_front", "ParetoPoint", "ParetoResult", "SWEEPS", "RULES", "DEFAULT_SWEEP"]
