"""What commissioning checks, as constraints ``g(theta) <= 0`` of a tuning run.

A tuning run minimises the objective of :mod:`tuning.loss` *subject to* the limits a
commissioning engineer imposes, the same criteria the acceptance gate checks held out
(:mod:`tuning.acceptance`), here on the training batch, with the same grouping and a margin.
Every constraint value is normalised so that 0 is the limit and +1 is "twice the limit"
(``g = statistic / limit - 1``). Standstill and tracking are checked per *cell* =
(experiment, payload) over its plant perturbations and noise seeds, chatter and saturation
per experiment:

==============  ===========================================================  ===========
kind            statistic                                                     limit
==============  ===========================================================  ===========
``hold_u_std``  worst hold-window command std of the cell (V)                 absolute
``hold_p1_pp``  worst hold-window p1 peak-to-peak of the cell (Pa)            absolute
``hold_p2_pp``  worst hold-window p2 peak-to-peak of the cell (Pa)            absolute
``hold_osc``    worst ``min(amp / amp_min, amp / (ratio x floor))`` of the    1
                dominant 2-20 Hz command amplitude (the acceptance flags an
                oscillation when both exceed 1)
``max_error``   mean settled max error of the cell (m), feasible moves only   x initial +
``rms_error``   mean settled RMS error of the cell (m), feasible moves only   x initial +
``chatter``     mean du_rms of the experiment (V)                             x initial
``saturation``  mean share of samples at the valve limit of the experiment    initial +
==============  ===========================================================  ===========

Hold constraints exist only for experiments whose reference stands still long enough inside
the tuning horizon (the sine never stops); error constraints only where the move is feasible
(:func:`tuning.acceptance.feasibility_table`: a move that needs more force than the cylinder
delivers saturates whatever the gains). ``hold_osc`` needs the rollout's oscillation bank,
which only the forward evaluation runs (CMA-ES, validation); the gradient sees ``g = -1``
there (its hold std and pressure limits still catch a limit cycle).

The structure (which rows each constraint reduces over) is a hashable
:class:`ConstraintSet`, a static argument of the jitted evaluators; the *limits* are a
traced vector (:func:`scales`), so K Pareto tunings with different limits share one
compiled program.

Two solvers use them:

- the gradient loop: an augmented Lagrangian (:func:`al_penalty`, :func:`al_update`),
  ``L = f + sum_j (max(0, lam_j + mu g_j)^2 - lam_j^2) / (2 mu)``, multipliers updated every
  few steps (``lam <- max(0, lam + mu g)``), ``mu`` grown while the violation does not shrink;
- CMA-ES: pycma's own ``ConstrainedFitnessAL`` gets ``f`` and the vector ``g``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from hydroarc_jax.rollout import Metrics

from .limits import Limits  # noqa: F401  (re-exported: the limits' home is tuning.limits)

#: Kinds of constraint, in the order of :func:`_stats`.
KINDS = ("hold_u_std", "hold_p1_pp", "hold_p2_pp", "hold_osc", "chatter", "saturation",
         "max_error", "rms_error")
#: Kinds that reduce by max over the cell's seeds (every rollout must hold still); the
#: others by the mean (as the acceptance does).
_MAX_KINDS = frozenset({0, 1, 2, 3})


@dataclass(frozen=True)
class ConstraintSet:
    """Which constraint reduces over which scenario rows (hashable: a static jit argument).

    ``kinds[j]`` indexes :data:`KINDS`, ``members[j]`` are the rows of constraint j,
    ``names[j]`` reads e.g. ``hold_u_std[fast-p2p 45 kg valve_hz x0.7]``."""

    names: tuple = ()
    kinds: tuple = ()
    members: tuple = ()  # tuple of tuples of row indices
    n_rows: int = 0

    @property
    def size(self) -> int:
        return len(self.names)

    def kind_name(self, j: int) -> str:
        return KINDS[self.kinds[j]]

    def mask(self) -> np.ndarray:
        m = np.zeros((self.size, self.n_rows))
        for j, rows in enumerate(self.members):
            m[j, list(rows)] = 1.0
        return m


def perturbation_label(pert) -> str:
    if not pert:
        return "nominal"
    return ", ".join(f"{k} x{float(v):g}" for k, v in sorted(dict(pert).items()))


def build_constraints(labels: list, limits: Limits, has_hold: dict,
                      feasible: dict | None = None) -> ConstraintSet:
    """The constraint structure of a training batch with ``labels`` (``make_batch``'s).

    ``has_hold[experiment]``: the experiment stands still long enough inside the horizon;
    ``feasible[(experiment, payload)]``: its move is feasible (default: every move)."""
    feasible = feasible or {}
    cells: dict = {}
    exps: dict = {}
    for i, lab in enumerate(labels):
        cells.setdefault((lab["experiment"], float(lab["payload_kg"])), []).append(i)
        exps.setdefault(lab["experiment"], []).append(i)
    names, kinds, members = [], [], []

    def add(kind, where, rows):
        names.append(f"{kind}[{where}]")
        kinds.append(KINDS.index(kind))
        members.append(tuple(rows))

    for (exp, pay), rows in cells.items():
        where = f"{exp} {pay:g} kg"
        if has_hold.get(exp, False):
            for kind, lim in (("hold_u_std", limits.hold_u_std_V),
                              ("hold_p1_pp", limits.hold_p1_pp_MPa),
                              ("hold_p2_pp", limits.hold_p2_pp_MPa),
                              ("hold_osc", limits.hold_osc_amp_V)):
                if lim is not None:
                    add(kind, where, rows)
        if limits.error_ratio is not None and feasible.get((exp, pay), True):
            add("max_error", where, rows)
            add("rms_error", where, rows)
    for exp, rows in exps.items():
        if limits.chatter_ratio is not None:
            add("chatter", exp, rows)
        if limits.saturation_increase is not None:
            add("saturation", exp, rows)
    return ConstraintSet(tuple(names), tuple(kinds), tuple(members), len(labels))


def _stats(m: Metrics, limits_osc=(0.135, 5.4)):
    """(len(KINDS), N) matrix of the per-scenario statistics the constraints reduce.

    The oscillation statistic is already relative: min(amp / amp_min, amp / (ratio floor));
    its limit is 1."""
    shape = jnp.shape(m.du_rms)
    f = lambda a: jnp.broadcast_to(jnp.asarray(a, dtype=float), shape)
    amp, floor = f(m.hold_osc_amp), f(m.hold_osc_floor)
    amp_min, ratio = limits_osc
    osc = jnp.minimum(amp / amp_min, amp / jnp.maximum(ratio * floor, 1e-9))
    return jnp.stack([f(m.hold_u_std), f(m.hold_p1_pp), f(m.hold_p2_pp), osc, f(m.du_rms),
                      f(m.saturation_fraction), f(m.max_error_settled),
                      f(m.rms_error_settled)])


def reduce_stats(m: Metrics, cset: ConstraintSet, osc=(0.135, 5.4)):
    """The raw statistic of every constraint (shape (m,)); traceable, differentiable."""
    if cset.size == 0:
        return jnp.zeros((0,))
    stats = _stats(m, osc)
    x = stats[np.asarray(cset.kinds)]  # (m, N)
    mask = cset.mask()
    is_max = np.array([k in _MAX_KINDS for k in cset.kinds])
    mx = jnp.max(jnp.where(mask > 0, x, -jnp.inf), axis=1)
    mean = jnp.sum(jnp.where(mask > 0, x, 0.0), axis=1) / np.maximum(mask.sum(axis=1), 1.0)
    return jnp.where(is_max, mx, mean)


def constraint_values(m: Metrics, cset: ConstraintSet, scale, osc=(0.135, 5.4)):
    """``g = statistic / scale - 1`` (shape (m,)); ``scale`` from :func:`scales`."""
    return reduce_stats(m, cset, osc) / scale - 1.0


def osc_params(limits: Limits) -> tuple:
    """The static (amp_min, floor ratio) of the oscillation statistic."""
    amp = limits.hold_osc_amp_V if limits.hold_osc_amp_V is not None else 1.0
    return (float(amp), float(limits.hold_osc_floor_ratio))


def scales(cset: ConstraintSet, limits: Limits, reference: np.ndarray) -> np.ndarray:
    """The limit of every constraint in its statistic's unit: absolute limits as given,
    relative ones from the initial gains' statistic ``reference`` (same order)."""
    ref = np.asarray(reference, dtype=float)
    out = np.empty(cset.size)
    for j, k in enumerate(cset.kinds):
        kind = KINDS[k]
        if kind == "hold_u_std":
            v = limits.hold_u_std_V
        elif kind == "hold_p1_pp":
            v = limits.hold_p1_pp_MPa * 1e6
        elif kind == "hold_p2_pp":
            v = limits.hold_p2_pp_MPa * 1e6
        elif kind == "hold_osc":
            v = 1.0
        elif kind == "chatter":
            v = limits.chatter_ratio * ref[j]
        elif kind == "saturation":
            v = ref[j] + limits.saturation_increase
        else:  # max_error, rms_error
            v = limits.error_ratio * ref[j] + limits.error_abs_m
        out[j] = max(float(v), 1e-12)
    return out


# -- augmented Lagrangian (gradient loop) -------------------------------------------------

def al_penalty(g, lam, mu):
    """sum_j (max(0, lam_j + mu g_j)^2 - lam_j^2) / (2 mu): 0 at a feasible point with
    lam = 0, the quadratic penalty mu/2 g^2 beyond the limit, and lam g near an active one."""
    return jnp.sum(jnp.maximum(0.0, lam + mu * g) ** 2 - lam * lam) / (2.0 * mu)


@dataclass
class ALState:
    """Multipliers and penalty of the gradient loop's augmented Lagrangian (JSON-able)."""

    lam: list
    mu: float = 10.0
    last_violation: float = float("inf")
    updates: int = 0

    def to_dict(self) -> dict:
        return {"lam": [float(v) for v in self.lam], "mu": float(self.mu),
                "last_violation": float(self.last_violation), "updates": int(self.updates)}

    @staticmethod
    def from_dict(d) -> "ALState":
        return ALState([float(v) for v in d["lam"]], float(d["mu"]),
                       float(d["last_violation"]), int(d["updates"]))


def al_update(state: ALState, g: np.ndarray, growth: float = 2.0, shrink: float = 0.75,
              mu_max: float = 1e4) -> ALState:
    """One outer step: ``lam <- max(0, lam + mu g)``; ``mu <- growth mu`` when the largest
    violation did not fall below ``shrink`` times the last one (bounded by ``mu_max``)."""
    g = np.asarray(g, dtype=float)
    lam = np.maximum(0.0, np.asarray(state.lam) + state.mu * g)
    viol = violation(g)
    mu = state.mu
    if viol > 0 and viol > shrink * state.last_violation:
        mu = min(mu * growth, mu_max)
    return ALState(lam.tolist(), float(mu), viol, state.updates + 1)


def violation(g) -> float:
    """The largest constraint violation (0 when feasible)."""
    g = np.asarray(g, dtype=float)
    return float(np.max(np.maximum(g, 0.0))) if g.size else 0.0


def better(f_new, v_new, f_old, v_old) -> bool:
    """Feasible-first comparison of two evaluated points: a feasible point beats an
    infeasible one; two feasible ones compare by objective, two infeasible ones by the
    largest violation."""
    if not np.isfinite(f_new):
        return False
    if v_old is None or not np.isfinite(f_old):
        return True
    if v_new <= 0.0 and v_old <= 0.0:
        return f_new < f_old
    if v_new <= 0.0 or v_old <= 0.0:
        return v_new <= 0.0
    return v_new < v_old


__all__ = ["KINDS", "Limits", "ConstraintSet", "build_constraints", "reduce_stats",
           "constraint_values", "scales", "osc_params", "al_penalty", "ALState", "al_update",
           "violation", "better", "perturbation_label"]
