"""Acceptance of tuned gains as data: the spec, the feasibility of each move, the evaluation.

What a commissioning engineer checks before signing gains off (``/docs/acceptance.md``;
background in the commissioning notes) is an :class:`AcceptanceSpec`, read from a JSON file
(the bundled default ``data/acceptance.json``, or a user's file). :func:`evaluate_acceptance`
judges the held-out metrics of the tuned gains against those of the initial gains and returns
an :class:`AcceptanceReport` that lists every criterion with its numbers, pass or fail. The
rollouts themselves are run by :mod:`tuning.validate` (the gate); this module does no
simulation, so the evaluation is cheap, pure and testable on synthetic numbers.

Criteria (``initial`` = the initial gains' value on the same scenarios; a *cell* is one
experiment at one payload, over all perturbations and noise seeds):

==============  ======================================================================  ============
kind            passes when (tuned gains)                                                over
==============  ======================================================================  ============
diverged        no rollout diverged (cause and step in the detail)                       cell, any
hold_u_std      hold-window command std <= ``hold_u_std_max_V``                          cell, worst
hold_p1_pp      hold-window p1 peak-to-peak <= ``hold_p1_pp_max_Pa`` (null: not checked) cell, worst
hold_p2_pp      hold-window p2 peak-to-peak <= ``hold_p2_pp_max_Pa``                     cell, worst
hold_osc        no oscillation flagged: flagged when the dominant 2-20 Hz amplitude is   cell, worst
                >= ``osc_amp_min_V`` *and* >= ``osc_floor_ratio_min`` x the noise floor
hold_pinned     share of adapted estimates at a bound <= limit (null: reported only)     cell, worst
max_error       (settled) max error <= initial (1 + rel_tol) + abs_tol; feasible cells   cell, mean
rms_error       (settled) RMS error, the same rule                                        cell, mean
chatter         du_rms <= ``du_rms_max_ratio`` x initial                                  experiment, mean
saturation      saturation share <= initial + ``max_increase``                            experiment, mean
==============  ======================================================================  ============

and once per evaluation: ``objective`` (the held-out objective, the tuning loss formula,
must improve: ``loss_tuned <= (1 - objective_min_relative) loss_initial``; unchanged gains
never pass), each of the spec's improvement ``targets`` (mean of a metric of one experiment
over its judged payloads must fall by ``min_relative``), and the coverage checks
(``coverage_hold``: a hold window of at least ``min_hold_s`` was observed; ``coverage_length``:
full-length experiments when the spec asks for them).

Standstill criteria exist for cells whose hold window holds at least ``min_hold_s`` (the
sine never stands still). Tracking is judged only where the move is *feasible*
(:func:`move_demand`): a move that needs more force than the cylinder can deliver saturates
the valve whatever the gains, and its error is physics, not tuning; such cells are reported
with ``judged: false``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from hydroarc_jax import input_limits, jsonfiles, plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import (
    EXPERIMENT_NAMES,
    experiment_order,
    get_experiment,
    is_experiment,
)
from hydroarc_jax.params import NUMERIC_FIELDS, PlantParams
from hydroarc_jax.rollout import DIVERGED_CAUSES

ACCEPTANCE_FORMAT = "hydroarc.acceptance"
DEFAULT_ACCEPTANCE_FILE = "acceptance.json"
TARGET_METRICS = ("max_error_settled", "rms_error_settled", "max_error", "rms_error")


# -- the spec --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenarios:
    """Held-out scenarios: experiments x payloads x perturbations x seeds."""

    experiments: tuple = ("fast-p2p", "slow-p2p", "sine")
    payloads_kg: tuple = (0.0, 7.5, 22.5, 37.5, 45.0)
    seeds: tuple = (1000, 1001)
    #: each a tuple of (plant field, multiplier) pairs; () is the nominal plant
    perturbations: tuple = ((), (("valve_hz", 0.7),), (("valve_hz", 1.3),))
    duration_s: float | None = None  # None: each experiment's full length

    def perturbation_dicts(self) -> list:
        return [dict(p) for p in self.perturbations]


@dataclass(frozen=True)
class Standstill:
    hold_u_std_max_V: float | None = 0.4
    hold_p1_pp_max_Pa: float | None = None
    hold_p2_pp_max_Pa: float | None = 1.0e6
    osc_amp_min_V: float = 0.15
    osc_floor_ratio_min: float = 6.0
    hold_pinned_fraction_max: float | None = None
    min_hold_s: float = 0.5


@dataclass(frozen=True)
class Tracking:
    settled: bool = True  # judge max/RMS error after the start-up window (rollout.SETTLE_S)
    max_error_rel_tol: float = 0.05
    rms_error_rel_tol: float = 0.05
    abs_tol_m: float = 1.0e-4


@dataclass(frozen=True)
class Target:
    """An improvement target: mean ``metric`` of ``experiment`` falls by ``min_relative``."""

    experiment: str
    metric: str = "max_error_settled"
    min_relative: float = 0.0
    payloads: str = "feasible"  # "feasible" (judged cells only) or "all"


@dataclass(frozen=True)
class AcceptanceSpec:
    """What the gate checks (see the module docstring). Load with :meth:`load`."""

    scenarios: Scenarios = Scenarios()
    standstill: Standstill = Standstill()
    du_rms_max_ratio: float = 1.1
    saturation_max_increase: float = 0.005
    tracking: Tracking = Tracking()
    objective_min_relative: float = 0.02
    targets: tuple = ()
    force_margin: float = 0.9
    description: str = ""
    source: str = "defaults"

    # -- reading -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None) -> "AcceptanceSpec":
        """Read and check a spec file; None reads the bundled ``data/acceptance.json``.
        Raises :class:`hydroarc_jax.errors.InputError` naming the file and the field."""
        p = Path(path) if path is not None else jsonfiles.data_path(DEFAULT_ACCEPTANCE_FILE)
        doc = jsonfiles.read_json(p)
        return cls.from_dict(doc, p, source=str(path) if path is not None
                             else f"bundled default (data/{DEFAULT_ACCEPTANCE_FILE})")

    @classmethod
    def from_dict(cls, doc: Mapping, path="<dict>", source: str | None = None):
        r = _Reader(path)
        r.keys(doc, "", {"format", "version", "description", "scenarios", "standstill",
                         "chatter", "saturation", "tracking", "improvement", "feasibility"},
                required={"format", "version"})
        if doc["format"] != ACCEPTANCE_FORMAT:
            raise InputError(f"expected {ACCEPTANCE_FORMAT!r}, got {doc['format']!r}",
                             path, "format")
        if doc["version"] != 1 or isinstance(doc["version"], bool):
            raise InputError(f"unsupported version {doc['version']!r} (this build reads 1)",
                             path, "version")
        d = AcceptanceSpec()
        sc = r.section(doc, "scenarios", {"experiments", "payloads_kg", "seeds",
                                          "perturbations", "duration_s"})
        scen = Scenarios(
            experiments=r.experiments(sc, "scenarios.experiments", d.scenarios.experiments),
            payloads_kg=r.numbers(sc, "scenarios.payloads_kg", d.scenarios.payloads_kg, lo=0.0),
            seeds=r.seeds(sc, "scenarios.seeds", d.scenarios.seeds),
            perturbations=r.perturbations(sc, "scenarios.perturbations",
                                          d.scenarios.perturbations),
            duration_s=r.number(sc, "scenarios.duration_s", d.scenarios.duration_s,
                                nullable=True, lo=0.0, strict=True),
        )
        try:  # the CLI's limits: the absolute payload range (10x the rating), no repeats
            input_limits.check_payloads(scen.payloads_kg, allow_outside=True,
                                        field="scenarios.payloads_kg")
        except InputError as e:
            raise InputError(e.message, path, "scenarios.payloads_kg") from None
        st = r.section(doc, "standstill", set(Standstill.__dataclass_fields__))
        ds = d.standstill
        stand = Standstill(
            hold_u_std_max_V=r.number(st, "standstill.hold_u_std_max_V", ds.hold_u_std_max_V,
                                      nullable=True, lo=0.0),
            hold_p1_pp_max_Pa=r.number(st, "standstill.hold_p1_pp_max_Pa",
                                       ds.hold_p1_pp_max_Pa, nullable=True, lo=0.0),
            hold_p2_pp_max_Pa=r.number(st, "standstill.hold_p2_pp_max_Pa",
                                       ds.hold_p2_pp_max_Pa, nullable=True, lo=0.0),
            osc_amp_min_V=r.number(st, "standstill.osc_amp_min_V", ds.osc_amp_min_V, lo=0.0),
            osc_floor_ratio_min=r.number(st, "standstill.osc_floor_ratio_min",
                                         ds.osc_floor_ratio_min, lo=0.0),
            hold_pinned_fraction_max=r.number(st, "standstill.hold_pinned_fraction_max",
                                              ds.hold_pinned_fraction_max, nullable=True,
                                              lo=0.0, hi=1.0),
            min_hold_s=r.number(st, "standstill.min_hold_s", ds.min_hold_s, lo=0.0,
                                strict=True),
        )
        ch = r.section(doc, "chatter", {"du_rms_max_ratio"})
        sa = r.section(doc, "saturation", {"max_increase"})
        tr = r.section(doc, "tracking", set(Tracking.__dataclass_fields__))
        dt = d.tracking
        settled = tr.get("settled", dt.settled)
        if not isinstance(settled, bool):
            raise InputError(f"expected true or false, got {settled!r}", path,
                             "tracking.settled")
        track = Tracking(
            settled=settled,
            max_error_rel_tol=r.number(tr, "tracking.max_error_rel_tol", dt.max_error_rel_tol,
                                       lo=0.0),
            rms_error_rel_tol=r.number(tr, "tracking.rms_error_rel_tol", dt.rms_error_rel_tol,
                                       lo=0.0),
            abs_tol_m=r.number(tr, "tracking.abs_tol_m", dt.abs_tol_m, lo=0.0),
        )
        im = r.section(doc, "improvement", {"objective_min_relative", "targets"})
        fe = r.section(doc, "feasibility", {"force_margin"})
        return cls(
            scenarios=scen, standstill=stand,
            du_rms_max_ratio=r.number(ch, "chatter.du_rms_max_ratio", d.du_rms_max_ratio,
                                      lo=0.0, strict=True),
            saturation_max_increase=r.number(sa, "saturation.max_increase",
                                             d.saturation_max_increase, lo=0.0, hi=1.0),
            tracking=track,
            objective_min_relative=r.number(im, "improvement.objective_min_relative",
                                            d.objective_min_relative, lo=0.0, hi=1.0),
            targets=r.targets(im, "improvement.targets"),
            force_margin=r.number(fe, "feasibility.force_margin", d.force_margin, lo=0.0,
                                  strict=True),
            description=r.text(doc, "description", ""),
            source=source if source is not None else str(path),
        )

    def to_dict(self) -> dict:
        """The JSON document of this spec (``from_dict(to_dict())`` gives it back)."""
        s = self.scenarios
        return {
            "format": ACCEPTANCE_FORMAT, "version": 1, "description": self.description,
            "scenarios": {"experiments": list(s.experiments),
                          "payloads_kg": [float(p) for p in s.payloads_kg],
                          "seeds": [int(x) for x in s.seeds],
                          "perturbations": s.perturbation_dicts(),
                          "duration_s": s.duration_s},
            "standstill": asdict(self.standstill),
            "chatter": {"du_rms_max_ratio": self.du_rms_max_ratio},
            "saturation": {"max_increase": self.saturation_max_increase},
            "tracking": asdict(self.tracking),
            "improvement": {"objective_min_relative": self.objective_min_relative,
                            "targets": [asdict(t) for t in self.targets]},
            "feasibility": {"force_margin": self.force_margin},
        }


class _Reader:
    """Field checks of a spec document, each error naming the file and the dotted field."""

    def __init__(self, path):
        self.path = path

    def err(self, msg, fieldname):
        return InputError(msg, self.path, fieldname)

    def keys(self, obj, prefix, allowed, required=()):
        if not isinstance(obj, Mapping):
            raise self.err(f"expected an object, got {type(obj).__name__}", prefix or None)
        for k in obj:
            if k not in allowed:
                raise self.err(f"unknown field (valid: {', '.join(sorted(allowed))})",
                               f"{prefix}.{k}" if prefix else k)
        for k in required:
            if k not in obj:
                raise self.err("missing field", f"{prefix}.{k}" if prefix else k)

    def section(self, doc, name, allowed):
        obj = doc.get(name, {})
        self.keys(obj, name, allowed)
        return obj

    def number(self, obj, name, default, nullable=False, lo=None, hi=None, strict=False):
        key = name.rsplit(".", 1)[-1]
        if key not in obj:
            return default
        v = obj[key]
        if v is None:
            if nullable:
                return None
            raise self.err("expected a number, got null", name)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(f"expected a number, got {v!r}", name)
        v = float(v)
        if not math.isfinite(v):
            raise self.err(f"expected a finite number, got {v!r}", name)
        if lo is not None and (v < lo or (strict and v == lo)):
            raise self.err(f"must be {'>' if strict else '>='} {lo:g}, got {v:g}", name)
        if hi is not None and v > hi:
            raise self.err(f"must be <= {hi:g}, got {v:g}", name)
        return v

    def text(self, obj, name, default):
        v = obj.get(name, default)
        if not isinstance(v, str):
            raise self.err(f"expected a string, got {v!r}", name)
        return v

    def _list(self, obj, name):
        key = name.rsplit(".", 1)[-1]
        v = obj[key]
        if not isinstance(v, list):
            raise self.err(f"expected a list, got {v!r}", name)
        return v

    def experiments(self, obj, name, default):
        if name.rsplit(".", 1)[-1] not in obj:
            return tuple(default)
        v = self._list(obj, name)
        if not v:
            raise self.err("expected at least one experiment", name)
        for i, e in enumerate(v):
            if not isinstance(e, str) or not is_experiment(e):
                raise self.err(f"unknown experiment {e!r}; valid: {', '.join(EXPERIMENT_NAMES)}, "
                               "FILE.json:NAME or FILE.csv (a path relative to the working "
                               "folder)", f"{name}[{i}]")
        return tuple(v)

    def numbers(self, obj, name, default, lo=None):
        if name.rsplit(".", 1)[-1] not in obj:
            return tuple(default)
        v = self._list(obj, name)
        if not v:
            raise self.err("expected at least one value", name)
        return tuple(self._num_item(x, f"{name}[{i}]", lo) for i, x in enumerate(v))

    def _num_item(self, x, name, lo):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise self.err(f"expected a finite number, got {x!r}", name)
        if lo is not None and x < lo:
            raise self.err(f"must be >= {lo:g}, got {x:g}", name)
        return float(x)

    def seeds(self, obj, name, default):
        if name.rsplit(".", 1)[-1] not in obj:
            return tuple(default)
        v = self._list(obj, name)
        if not v:
            raise self.err("expected at least one seed", name)
        for i, s in enumerate(v):
            if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**32:
                raise self.err(f"expected an integer in [0, 2^32), got {s!r}", f"{name}[{i}]")
        return tuple(v)

    def perturbations(self, obj, name, default):
        if name.rsplit(".", 1)[-1] not in obj:
            return tuple(default)
        v = self._list(obj, name)
        if not v:
            raise self.err("expected at least one perturbation ({} is the nominal plant)", name)
        valid = set(NUMERIC_FIELDS) | {"kq"}
        out = []
        for i, p in enumerate(v):
            if not isinstance(p, Mapping):
                raise self.err(f"expected an object {{field: multiplier}}, got {p!r}",
                               f"{name}[{i}]")
            items = []
            for k, m in p.items():
                if k not in valid:
                    raise self.err(f"unknown plant field {k!r}", f"{name}[{i}].{k}")
                items.append((k, self._num_item(m, f"{name}[{i}].{k}", 0.0)))
                if items[-1][1] <= 0:
                    raise self.err(f"a multiplier must be > 0, got {m!r}", f"{name}[{i}].{k}")
            out.append(tuple(sorted(items)))
        return tuple(out)

    def targets(self, obj, name):
        if "targets" not in obj:
            return ()
        v = self._list(obj, name)
        out = []
        for i, t in enumerate(v):
            where = f"{name}[{i}]"
            self.keys(t, where, {"experiment", "metric", "min_relative", "payloads"},
                      required={"experiment", "min_relative"})
            if not isinstance(t["experiment"], str) or not is_experiment(t["experiment"]):
                raise self.err(f"unknown experiment {t['experiment']!r}", f"{where}.experiment")
            metric = t.get("metric", "max_error_settled")
            if metric not in TARGET_METRICS:
                raise self.err(f"unknown metric {metric!r}; valid: {', '.join(TARGET_METRICS)}",
                               f"{where}.metric")
            pay = t.get("payloads", "feasible")
            if pay not in ("feasible", "all"):
                raise self.err(f"expected 'feasible' or 'all', got {pay!r}", f"{where}.payloads")
            mr = self.number(t, f"{where}.min_relative", 0.0, hi=1.0)
            out.append(Target(t["experiment"], metric, mr, pay))
        return tuple(out)


def load_acceptance(path: str | Path | None = None) -> AcceptanceSpec:
    """:meth:`AcceptanceSpec.load` (None: the bundled default)."""
    return AcceptanceSpec.load(path)


# -- feasibility -----------------------------------------------------------------------------

def move_demand(experiment: str, params: PlantParams, payload_kg: float,
                Ts: float = 1e-3) -> float:
    """Peak over the reference of (hydraulic force the move needs) / (force the cylinder can
    deliver at that velocity with the valve fully open).

    Needed: ``m_eff(x) a + (J0 + J1) q' q'' v^2 + F_f(v) - f_dist`` along xLd (spec 1.1, 1.2).
    Deliverable in the direction of that force, at velocity v, with the valve at +-u_max:
    ``A1 (Ps - Pr - (A1 v / (kq1 u_max))^2) - A2 (A2 v / (kq2 u_max))^2`` pushing while
    extending (the orifice drops of both chambers eat into the supply pressure), the mirror
    image pulling while retracting, and the stall force (``A1 (Ps - Pr)`` or
    ``A2 (Ps - Pr)``) when the force opposes the motion (braking). A ratio above 1 means the
    valve saturates whatever the gains.
    """
    import jax
    import jax.numpy as jnp

    from hydroarc_jax.friction import friction_force
    from hydroarc_jax.geometry import gravity_force, kinematics

    exp = get_experiment(experiment)
    x = np.asarray(exp.x_ref(Ts))
    v = np.gradient(x, Ts)
    a = np.gradient(v, Ts)
    t = params._replace(payload_kg=float(payload_kg))
    q, dq, d2q = jax.vmap(lambda xx: kinematics(xx, t))(jnp.asarray(x))
    fg = np.asarray(gravity_force(q, dq, t))  # zero without a gravity block
    dq, d2q = np.asarray(dq), np.asarray(d2q)
    J = t.J0 + t.J1
    F = J * dq * dq * a + J * dq * d2q * v * v + np.asarray(friction_force(jnp.asarray(v), t))
    F = F - t.f_dist - fg
    dP = t.Ps - t.Pr
    vp, vm = np.maximum(v, 0.0), np.maximum(-v, 0.0)
    drop1 = lambda vv: (t.A1 * vv / (t.kq1 * t.u_max)) ** 2
    drop2 = lambda vv: (t.A2 * vv / (t.kq2 * t.u_max)) ** 2
    f_push = t.A1 * (dP - drop1(vp)) - t.A2 * drop2(vp)
    f_pull = t.A2 * (dP - drop2(vm)) - t.A1 * drop1(vm)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(F >= 0, F / f_push, -F / f_pull)
        r = np.where(((F >= 0) & (f_push <= 0)) | ((F < 0) & (f_pull <= 0)), np.inf, r)
    return float(np.max(r))


def feasibility_table(experiments: Sequence[str], payloads_kg: Sequence[float],
                      params: PlantParams, force_margin: float, Ts: float = 1e-3) -> list:
    """[{experiment, payload_kg, demand, feasible}]: feasible when demand <= force_margin
    (the margin leaves the feedback some valve authority)."""
    rows = []
    for e in experiments:
        for p in payloads_kg:
            d = move_demand(e, params, p, Ts)
            rows.append({"experiment": e, "payload_kg": float(p), "demand": d,
                         "feasible": bool(d <= force_margin)})
    return rows


# -- the evaluation --------------------------------------------------------------------------

@dataclass
class Criterion:
    """One checked criterion: its numbers and the verdict. ``judged`` false: reported, not
    counted (an infeasible move's tracking)."""

    kind: str
    passed: bool
    value: float
    limit: float
    unit: str
    experiment: str = ""
    payload_kg: float | None = None
    judged: bool = True
    reference: float | None = None  # the initial gains' value, where the limit derives from it
    detail: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        where = " ".join(x for x in (self.experiment, "" if self.payload_kg is None
                                     else f"{self.payload_kg:g} kg") if x)
        return f"{self.kind}" + (f" [{where}]" if where else "")

    def describe(self) -> str:
        ref = "" if self.reference is None else f" (initial {self.reference:.4g})"
        if not math.isfinite(self.limit):
            return (f"{self.label}: {self.value:.4g} {self.unit}{ref}: "
                    + ("reported only" if not self.judged else
                       "FAIL" if not self.passed else "pass")
                    + (f"; {self.detail['note']}" if "note" in self.detail else ""))
        verdict = "pass" if self.passed else "FAIL"
        if not self.judged:
            verdict = "not judged"
        note = f"; {self.detail['note']}" if "note" in self.detail else ""
        return (f"{self.label}: {self.value:.4g} {self.unit} vs limit {self.limit:.4g}"
                f"{ref}: {verdict}{note}")


@dataclass
class AcceptanceReport:
    """Outcome of :func:`evaluate_acceptance`; ``to_dict()`` is the ``acceptance`` block of
    validation.json and gains.json."""

    passed: bool
    criteria: list
    feasibility: list
    spec: dict
    source: str
    cells: list = field(default_factory=list)

    @property
    def failed(self) -> list:
        return [c for c in self.criteria if c.judged and not c.passed]

    def reasons(self, limit: int = 12) -> list:
        """One line per failed criterion (the first ``limit``, then a count)."""
        out = [c.describe() for c in self.failed[:limit]]
        if len(self.failed) > limit:
            out.append(f"... and {len(self.failed) - limit} more failed criteria")
        return out

    def summary(self) -> dict:
        kinds = sorted({c.kind for c in self.criteria})
        return {k: {"checked": sum(1 for c in self.criteria if c.kind == k and c.judged),
                    "failed": sum(1 for c in self.failed if c.kind == k)} for k in kinds}

    def to_dict(self) -> dict:
        crit = []
        for c in self.criteria:
            d = asdict(c)
            d["label"] = c.label
            crit.append(d)
        # strict JSON: a limit that is not set, an infinite demand become null
        doc = {"passed": bool(self.passed), "source": self.source, "summary": self.summary(),
               "failed": [c.describe() for c in self.failed], "criteria": crit,
               "feasibility": self.feasibility, "cells": self.cells, "spec": self.spec}
        return jsonfiles.to_jsonable(doc, nonfinite_as_null=True)


def perturbation_label(pert: Mapping) -> str:
    if not pert:
        return "nominal"
    return ", ".join(f"{k} x{float(v):g}" for k, v in sorted(pert.items()))


#: Metrics fields a scenario row carries (see :func:`metric_rows`).
ROW_FIELDS = ("max_error", "rms_error", "max_error_settled", "rms_error_settled", "du_rms",
              "saturation_fraction", "diverged", "diverged_step", "diverged_cause",
              "hold_samples", "hold_u_std", "hold_p1_pp", "hold_p2_pp", "hold_osc_amp",
              "hold_osc_hz", "hold_osc_floor", "hold_pinned_fraction")


def metric_rows(metrics, labels: Sequence[Mapping]) -> list:
    """Scenario rows for :func:`evaluate_acceptance` from batched Metrics (fields (N,)) and
    the labels of :func:`hydroarc_jax.scenarios.make_batch` (same order)."""
    cols = {f: np.asarray(getattr(metrics, f)) for f in ROW_FIELDS}
    rows = []
    for i, lab in enumerate(labels):
        row = {"experiment": lab["experiment"], "payload_kg": float(lab["payload_kg"]),
               "perturbation": dict(lab.get("perturbation", {})), "seed": int(lab["seed"])}
        row.update({f: cols[f][i].item() for f in ROW_FIELDS})
        rows.append(row)
    return rows


def _group(rows, per_payload: bool = True):
    """{(experiment, payload) or (experiment,): rows} (all perturbations and seeds)."""
    out = {}
    for r in rows:
        key = (r["experiment"], float(r["payload_kg"])) if per_payload else (r["experiment"],)
        out.setdefault(key, []).append(r)
    return out


def _scenario_key(r):
    return (r["experiment"], float(r["payload_kg"]), perturbation_label(r["perturbation"]),
            int(r["seed"]))


def _osc_flagged(r, st: Standstill) -> bool:
    amp, floor = r["hold_osc_amp"], r["hold_osc_floor"]
    return bool(amp >= st.osc_amp_min_V and amp >= st.osc_floor_ratio_min * floor)


def _mean(rows, f):
    return float(np.mean([r[f] for r in rows]))


def _where(r) -> dict:
    return {"perturbation": perturbation_label(r["perturbation"]), "seed": int(r["seed"])}


def evaluate_acceptance(spec: AcceptanceSpec, tuned_rows: Sequence[Mapping],
                        initial_rows: Sequence[Mapping], params: PlantParams | None = None, *,
                        loss_tuned: float | None = None, loss_initial: float | None = None,
                        duration_s: float | None = None, feasibility: list | None = None,
                        Ts: float = 1e-3) -> AcceptanceReport:
    """Judge the tuned gains' scenario rows against the initial gains' (paired: the same
    scenarios in both, see :func:`metric_rows`).

    Groups: divergence, standstill (worst case) and tracking (mean) per (experiment,
    payload) over its perturbations and seeds; chatter and saturation (means) per experiment.
    ``loss_tuned``/``loss_initial``: the held-out objective of both gain sets (None: the
    objective criterion fails as not evaluated). ``duration_s``: the horizon the rows were
    simulated with (None: full length). ``feasibility``: a :func:`feasibility_table` (None:
    computed from ``params``, the bundled plant when that is None too).
    """
    st, tr = spec.standstill, spec.tracking
    if sorted(map(_scenario_key, tuned_rows)) != sorted(map(_scenario_key, initial_rows)):
        raise ValueError("tuned and initial rows cover different scenarios")
    tuned, initial = _group(tuned_rows), _group(initial_rows)
    order = lambda k: (experiment_order(k[0]),) + tuple(k[1:])
    experiments = sorted({k[0] for k in tuned}, key=experiment_order)
    payloads = sorted({k[1] for k in tuned})
    if feasibility is None:
        params = params if params is not None else plant_files.load_params()
        feasibility = feasibility_table(experiments, payloads, params, spec.force_margin, Ts)
    feasible = {(f["experiment"], float(f["payload_kg"])): f["feasible"] for f in feasibility}
    err_max = "max_error_settled" if tr.settled else "max_error"
    err_rms = "rms_error_settled" if tr.settled else "rms_error"

    crit: list[Criterion] = []
    cells_out = []
    hold_seen = False
    for key in sorted(tuned, key=order):
        exp, pay = key
        T, I = tuned[key], initial[key]
        at = dict(experiment=exp, payload_kg=pay)
        # divergence
        div = [r for r in T if r["diverged"]]
        crit.append(Criterion("diverged", not div, float(len(div)), 0.0, "rollouts", **at,
                              detail={"rollouts": len(T), "diverged": [
                                  {**_where(r), "cause": int(r["diverged_cause"]),
                                   "cause_text": DIVERGED_CAUSES.get(int(r["diverged_cause"]), "?"),
                                   "step": int(r["diverged_step"])} for r in div]}))
        # standstill: the worst rollout of the cell (every perturbation, every seed)
        hold_s = min(r["hold_samples"] for r in T) * Ts
        if hold_s >= st.min_hold_s and hold_s > 0:
            hold_seen = True
            for f, lim, unit in (("hold_u_std", st.hold_u_std_max_V, "V"),
                                 ("hold_p1_pp", st.hold_p1_pp_max_Pa, "Pa"),
                                 ("hold_p2_pp", st.hold_p2_pp_max_Pa, "Pa")):
                if lim is not None:
                    w = max(T, key=lambda r: r[f])
                    crit.append(Criterion(f, w[f] <= lim, w[f], lim, unit, **at,
                                          reference=max(r[f] for r in I),
                                          detail={"worst": _where(w), "hold_s": hold_s}))
            flagged = [r for r in T if _osc_flagged(r, st)]
            w = max(T, key=lambda r: (_osc_flagged(r, st), r["hold_osc_amp"]))
            crit.append(Criterion(
                "hold_osc", not flagged, w["hold_osc_amp"], st.osc_amp_min_V, "V", **at,
                reference=max(r["hold_osc_amp"] for r in I),
                detail={"hz": w["hold_osc_hz"], "floor_V": w["hold_osc_floor"],
                        "ratio": w["hold_osc_amp"] / max(w["hold_osc_floor"], 1e-12),
                        "ratio_min": st.osc_floor_ratio_min, "worst": _where(w),
                        "flagged": [_where(r) for r in flagged], "hold_s": hold_s}))
            lim = st.hold_pinned_fraction_max
            w = max(T, key=lambda r: r["hold_pinned_fraction"])
            crit.append(Criterion("hold_pinned", lim is None or w["hold_pinned_fraction"] <= lim,
                                  w["hold_pinned_fraction"],
                                  float("inf") if lim is None else lim, "-", **at,
                                  judged=lim is not None,
                                  reference=max(r["hold_pinned_fraction"] for r in I),
                                  detail={"worst": _where(w), **({} if lim is not None
                                                                 else {"note": "reported only"})}))
        # tracking, where the move is feasible
        ok = feasible.get((exp, pay), True)
        for kind, f, rel in (("max_error", err_max, tr.max_error_rel_tol),
                             ("rms_error", err_rms, tr.rms_error_rel_tol)):
            v, ref = _mean(T, f), _mean(I, f)
            lim = ref * (1.0 + rel) + tr.abs_tol_m
            detail = {"metric": f}
            if not ok:
                detail["note"] = "infeasible move: the valve saturates whatever the gains"
            crit.append(Criterion(kind, (v <= lim) or not ok, v, lim, "m", **at, judged=ok,
                                  reference=ref, detail=detail))
        cells_out.append({**at, "feasible": ok, "rollouts": len(T),
                          "tuned": {f: _mean(T, f) for f in ROW_FIELDS if f != "diverged_step"},
                          "initial": {f: _mean(I, f) for f in ROW_FIELDS
                                      if f != "diverged_step"}})
    # valve activity, per experiment
    t_exp, i_exp = _group(tuned_rows, False), _group(initial_rows, False)
    for key in sorted(t_exp, key=order):
        T, I = t_exp[key], i_exp[key]
        du_t, du_i = _mean(T, "du_rms"), _mean(I, "du_rms")
        lim = spec.du_rms_max_ratio * du_i
        crit.append(Criterion("chatter", du_t <= lim, du_t, lim, "V", experiment=key[0],
                              reference=du_i, detail={"ratio": du_t / du_i if du_i else
                                                      float("inf")}))
        sat_t, sat_i = _mean(T, "saturation_fraction"), _mean(I, "saturation_fraction")
        lim = sat_i + spec.saturation_max_increase
        crit.append(Criterion("saturation", sat_t <= lim, sat_t, lim, "-", experiment=key[0],
                              reference=sat_i))

    # once per evaluation
    if loss_tuned is None or loss_initial is None:
        crit.append(Criterion("objective", False, float("nan"), float("nan"), "-",
                              detail={"note": "no held-out objective was given"}))
    else:
        lim = (1.0 - spec.objective_min_relative) * loss_initial
        crit.append(Criterion("objective", bool(loss_tuned <= lim), float(loss_tuned), lim, "-",
                              reference=float(loss_initial),
                              detail={"min_relative": spec.objective_min_relative,
                                      "relative_change": loss_tuned / loss_initial - 1.0
                                      if loss_initial else float("nan")}))
    for tg in spec.targets:
        keys = [k for k in tuned if k[0] == tg.experiment
                and (tg.payloads == "all" or feasible.get(k, True))]
        if not keys:
            crit.append(Criterion("target", False, float("nan"), float("nan"), "m",
                                  experiment=tg.experiment,
                                  detail={"metric": tg.metric, "note": "no scenario to judge"}))
            continue
        v = float(np.mean([r[tg.metric] for k in keys for r in tuned[k]]))
        ref = float(np.mean([r[tg.metric] for k in keys for r in initial[k]]))
        lim = (1.0 - tg.min_relative) * ref
        crit.append(Criterion("target", v <= lim, v, lim, "m", experiment=tg.experiment,
                              reference=ref, detail={"metric": tg.metric,
                                                     "min_relative": tg.min_relative,
                                                     "payloads": sorted({k[1] for k in keys})}))
    crit.append(Criterion("coverage_hold", hold_seen, float(hold_seen), 1.0, "-",
                          detail={} if hold_seen else {
                              "note": f"no hold window of >= {st.min_hold_s:g} s: standstill "
                                      "was not checked (use full-length point-to-point moves)"}))
    want = spec.scenarios.duration_s
    short = []
    for e in experiments:
        need = get_experiment(e).duration if want is None else min(want, get_experiment(e).duration)
        got = get_experiment(e).duration if duration_s is None else duration_s
        if got + 0.5 * Ts < need:
            short.append(e)
    crit.append(Criterion("coverage_length", not short, float(len(short)), 0.0, "experiments",
                          detail={"note": f"cut shorter than the spec asks: {', '.join(short)}"}
                          if short else {}))
    passed = all(c.passed for c in crit if c.judged)
    return AcceptanceReport(passed=passed, criteria=crit, feasibility=feasibility,
                            spec=spec.to_dict(), source=spec.source, cells=cells_out)
