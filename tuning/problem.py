"""A tuning problem: the training batch, the objective and the constraints, and their two
evaluators, both sharded over the local devices (:mod:`hydroarc_jax.parallel`).

- :meth:`TuningProblem.evaluate`: a *population* of gain vectors (P, d), with one limits row
  each, as one vmapped forward batch of P x N rollouts split over the devices by population
  row (``shard_vmap``, the scenario batch replicated). It returns the objective, the
  constraint vector and health numbers per row. CMA-ES and the Pareto search use it.
- :meth:`TuningProblem.value_and_grad`: the augmented Lagrangian of one gain vector and its
  gradient, the scenario batch split over the devices (``shard_map`` inside the
  differentiated function; the gradient is the sum of the devices' parts). Adam uses it.

The compiled programs are cached per static structure (controller, tuned names, weights,
objective, constraint structure, plant configuration, mesh), so several problems with the
same shapes (tests, a benchmark's methods, resumed runs) compile once.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P

from hydroarc_jax.controllers import make_controller
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.parallel import BATCH_AXIS, batch_mesh, shard_vmap
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.rollout import default_hold_window, rollout
from hydroarc_jax.scenarios import ScenarioBatch, make_batch

from .acceptance import feasibility_table
from .config import ScenarioConfig
from .constraints import (ConstraintSet, Limits, al_penalty, build_constraints,
                          constraint_values, osc_params, reduce_stats, scales)
from .gain_space import GainSpace, gains_from_theta
from .loss import TRUTH_CONFIG, LossWeights, aggregate, parse_objective, per_scenario_loss

#: An experiment gets hold constraints when its reference stands still at least this long
#: inside the tuning horizon (the rollout's default hold window).
MIN_HOLD_S = 0.5


def hold_seconds(experiment: str, horizon_s: float | None, Ts: float = 1e-3) -> float:
    """Length of the default hold window of ``experiment`` cut to ``horizon_s`` (s)."""
    x = jnp.asarray(get_experiment(experiment).x_ref(Ts, horizon_s))
    t0, t1 = default_hold_window(x, Ts)
    return max(0.0, float(t1) - float(t0))


def build_batch(params: PlantParams, scen: ScenarioConfig):
    """The training batch of ``scen`` (experiments may have their own payload lists and
    horizons) and its labels: one :class:`ScenarioBatch` when every experiment has the same
    horizon, else a tuple of them, one per horizon (rows of one group share a length, so
    they vmap), the labels in the same order as the groups' rows."""
    perts = scen.perturbation_dicts
    groups: dict = {}
    for e in scen.experiments:
        groups.setdefault(scen.horizon_for(e), []).append(e)
    batches, labels = [], []
    for horizon, exps in groups.items():
        parts = [make_batch(params, [e], scen.payloads_for(e), scen.seeds, perts, horizon,
                            scen.Ts) for e in exps]
        labels += [lab for _, labs in parts for lab in labs]
        batches.append(jax.tree_util.tree_map(lambda *a: jnp.concatenate(a),
                                              *[b for b, _ in parts]))
    return (batches[0] if len(batches) == 1 else tuple(batches)), labels


def _groups(batch) -> tuple:
    """The batch as a tuple of same-length groups (one group: the batch itself)."""
    return (batch,) if isinstance(batch, ScenarioBatch) else tuple(batch)


def _join(trees):
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), *trees)


def _one_gain_metrics(theta, base, model, sp, batch, *, controller, names, config, Ts,
                      checkpoint, spectrum):
    """Metrics (N,) of one gain vector over a scenario batch (vmapped over scenarios; a
    tuple of groups is vmapped group by group and joined)."""
    gains = gains_from_theta(theta, base, names)
    ctrl = make_controller(controller, gains, model, Ts=Ts)

    def one(truth, s0, x_ref, noise):
        return rollout(ctrl, truth, s0, x_ref, noise, sp, config, record=False,
                       checkpoint=checkpoint, spectrum=spectrum)[1]

    return _join([jax.vmap(one)(b.truth, b.state0, b.x_ref, b.noise) for b in _groups(batch)])


def _summarise(m, batch, n, *, weights, objective, cset, scale, osc):
    m = jax.tree_util.tree_map(lambda a: a[:n], m)
    Ps = jnp.concatenate([b.truth.Ps for b in _groups(batch)])
    losses = per_scenario_loss(m, Ps[:n], weights)
    f = aggregate(losses, objective)
    g = constraint_values(m, cset, scale, osc)
    return f, g, m


@lru_cache(maxsize=32)
def _population_runner(controller, names, weights, objective, cset, osc, config, Ts,
                       spectrum, mesh):
    """run((thetas (P,d), scales (P,m)), (batch, base, model, sp)) -> dict of (P, ...)."""
    n = cset.n_rows

    def fn(row, shared):
        theta, scale = row
        batch, base, model, sp = shared
        m = _one_gain_metrics(theta, base, model, sp, batch, controller=controller,
                              names=names, config=config, Ts=Ts, checkpoint=False,
                              spectrum=spectrum)
        f, g, m = _summarise(m, batch, n, weights=weights, objective=objective, cset=cset,
                             scale=scale, osc=osc)
        return {"f": f, "g": g, "diverged": jnp.mean(m.diverged.astype(float)),
                "pinned": jnp.mean(m.hold_pinned_fraction),
                "stats": reduce_stats(m, cset, osc)}

    return shard_vmap(fn, mesh, shared=True)


@lru_cache(maxsize=32)
def _al_value_and_grad(controller, names, weights, objective, cset, osc, config, Ts, mesh,
                       group_rows=None):
    """jit((theta, lam, mu, scale, base, model, sp, batch) -> ((L, aux), dL/dtheta)).
    ``group_rows``: the true row counts of a grouped batch whose groups were padded for the
    devices (each group's padding is cut before the groups are joined)."""
    n = cset.n_rows
    n_dev = mesh.devices.size
    metrics = partial(_one_gain_metrics, controller=controller, names=names, config=config,
                      Ts=Ts, checkpoint=True, spectrum=False)
    if n_dev > 1:
        # each device differentiates its slice of scenarios; theta, gains and plant are
        # replicated, so reverse mode sums the devices' contributions to d/dtheta
        metrics = jax.shard_map(metrics, mesh=mesh,
                                in_specs=(P(), P(), P(), P(), P(BATCH_AXIS)),
                                out_specs=P(BATCH_AXIS), check_vma=False)
    if group_rows is not None:
        one_group = metrics

        def metrics(theta, base, model, sp, batch):
            return _join([jax.tree_util.tree_map(lambda a, k=k: a[:k],
                                                 one_group(theta, base, model, sp, b))
                          for b, k in zip(batch, group_rows)])

    def lagrangian(theta, lam, mu, scale, base, model, sp, batch):
        if group_rows is not None:  # the truth's Ps of the true rows, in the joined order
            batch_for_ps = tuple(jax.tree_util.tree_map(lambda a, k=k: a[:k], b)
                                 for b, k in zip(batch, group_rows))
        else:
            batch_for_ps = batch
        m = metrics(theta, base, model, sp, batch)
        f, g, m = _summarise(m, batch_for_ps, n, weights=weights, objective=objective,
                             cset=cset, scale=scale, osc=osc)
        value = f + al_penalty(g, lam, mu)
        return value, {"f": f, "g": g, "diverged": jnp.mean(m.diverged.astype(float)),
                       "pinned": jnp.mean(m.hold_pinned_fraction)}

    return jax.jit(jax.value_and_grad(lagrangian, has_aux=True))


def _pad_rows(tree, size):
    def pad(a):
        a = jnp.asarray(a)
        extra = size - a.shape[0]
        return a if extra == 0 else jnp.concatenate([a, jnp.repeat(a[-1:], extra, axis=0)])

    return jax.tree_util.tree_map(pad, tree)


@dataclass
class TuningProblem:
    """Everything an optimiser needs; build it with :meth:`create`."""

    controller: str
    params: PlantParams
    space: GainSpace
    scenarios: ScenarioConfig
    batch: ScenarioBatch
    labels: list
    weights: LossWeights
    objective: tuple
    limits: Limits
    cset: ConstraintSet
    sensor_params: SensorParams
    config: PlantConfig
    mesh: object
    reference: np.ndarray  # the initial gains' constraint statistics
    scale: np.ndarray  # the limits in the statistics' units (from ``limits``)
    initial_f: float
    hold_s: dict
    block: int = 1  # forward evaluations are padded to a multiple of this many rows
    #: the start's constraint values g (the start is judged like every evaluated point)
    initial_g: np.ndarray = None
    #: the training objective of the reference gains (the start's when no reference given)
    reference_f: float = float("nan")

    @staticmethod
    def create(controller: str, params: PlantParams, space: GainSpace,
               scenarios: ScenarioConfig = ScenarioConfig(), weights: LossWeights = LossWeights(),
               objective: str = "mean", limits: Limits = Limits(),
               sensor_params: SensorParams = SensorParams(), config: PlantConfig = TRUTH_CONFIG,
               devices=None, block: int | None = None,
               reference=None, reference_controller: str | None = None) -> "TuningProblem":
        """Build the batch and the constraint structure, and evaluate the initial gains once
        (the reference of the relative limits). ``block``: the population size the forward
        evaluator is compiled for (every forward call is padded to a multiple of it, so the
        reference, every generation and the final check share one program); None: the
        problem is for the gradient, and the reference comes from a gradient evaluation.
        ``reference``: a gains pytree the relative limits (chatter, saturation, error
        no-regression) are taken from instead of the start — the gate's reference gains, so
        the search and the gate measure "no worse" against the same gains.
        ``reference_controller``: the controller ``reference`` is for (default:
        ``controller``; another one is run through its own compiled evaluator)."""
        batch, labels = build_batch(params, scenarios)
        hold_s = {e: hold_seconds(e, scenarios.horizon_for(e), scenarios.Ts)
                  for e in scenarios.experiments}
        pays = sorted({float(lab["payload_kg"]) for lab in labels})
        feasible = {(r["experiment"], r["payload_kg"]): r["feasible"] for r in
                    feasibility_table(scenarios.experiments, pays, params, limits.force_margin,
                                      scenarios.Ts)}
        cset = build_constraints(labels, limits, {e: s >= MIN_HOLD_S for e, s in hold_s.items()},
                                 feasible)
        prob = TuningProblem(controller, params, space, scenarios, batch, labels, weights,
                             parse_objective(objective), limits, cset, sensor_params, config,
                             batch_mesh(devices), np.ones(cset.size), np.ones(cset.size),
                             float("nan"), hold_s, int(block or 1))
        def stats_at(p):
            theta0 = p.space.initial_theta()
            if block is not None:
                ev = p.evaluate(theta0[None, :], np.ones((1, cset.size)))
                return np.asarray(ev["stats"][0]), float(ev["f"][0])
            # g = stats / 1 - 1 at lam = 0
            (_, aux), _ = p.value_and_grad(theta0, np.zeros(cset.size), 1.0, np.ones(cset.size))
            return np.asarray(aux["g"]) + 1.0, float(aux["f"])

        stats0, f0 = stats_at(prob)
        stats, f_ref = stats0, f0
        if reference is not None and reference_controller not in (None, controller):
            # another controller's gains: the same batch and constraint structure, its own
            # evaluator (the gains' pytree type differs)
            ref_space = GainSpace.create(reference_controller, reference)
            stats, f_ref = stats_at(dataclasses.replace(prob, controller=reference_controller,
                                                        space=ref_space))
        elif reference is not None:
            # the same compiled program: the untuned gains (base) are an argument, not static
            ref_base = type(space.base)(*(np.asarray(v, dtype=float) for v in reference))
            ref_space = dataclasses.replace(space, base=ref_base)
            stats, f_ref = stats_at(dataclasses.replace(prob, space=ref_space))
        prob.reference = stats
        prob.scale = scales(cset, limits, prob.reference)
        prob.initial_f = f0
        prob.reference_f = f_ref
        # the start is a candidate like any evaluated point: its constraint values, so a
        # search can compare its points with it (feasible first) without evaluating it again
        prob.initial_g = np.asarray(stats0, dtype=float) / prob.scale - 1.0
        return prob

    # -- static structure --------------------------------------------------------------
    @property
    def n_devices(self) -> int:
        return int(self.mesh.devices.size)

    @property
    def constraint_names(self) -> tuple:
        return self.cset.names

    def _base(self):
        return type(self.space.base)(*(jnp.asarray(v) for v in self.space.base))

    def _static(self):
        return (self.controller, self.space.names, self.weights, self.objective, self.cset,
                osc_params(self.limits), self.config, self.scenarios.Ts)

    def scales_for(self, limits: Limits) -> np.ndarray:
        """The scale vector of other limits on the same structure (Pareto points)."""
        return scales(self.cset, limits, self.reference)

    # -- evaluators --------------------------------------------------------------------
    def evaluate(self, thetas, scale_rows=None, spectrum: bool | None = None) -> dict:
        """Forward evaluation of a population: ``thetas`` (P, d), ``scale_rows`` (P, m)
        (default: this problem's limits on every row). Returns numpy arrays: ``f`` (P,),
        ``g`` (P, m), ``diverged`` and ``pinned`` shares (P,), raw ``stats`` (P, m)."""
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        n = thetas.shape[0]
        if scale_rows is None:
            scale_rows = np.broadcast_to(self.scale, (n, self.cset.size))
        scale_rows = np.asarray(scale_rows, dtype=float)
        size = -(-n // self.block) * self.block
        if size > n:  # pad with copies of the first row: one compiled shape for every call
            thetas = np.concatenate([thetas, np.repeat(thetas[:1], size - n, axis=0)])
            scale_rows = np.concatenate([scale_rows, np.repeat(scale_rows[:1], size - n, 0)])
        spectrum = self.limits.hold_osc_amp_V is not None if spectrum is None else spectrum
        run = _population_runner(*self._static(), bool(spectrum), self.mesh)
        out = run((jnp.asarray(thetas), jnp.asarray(scale_rows)),
                  (self.batch, self._base(), self.params, self.sensor_params))
        return {k: np.asarray(v)[:n] for k, v in jax.device_get(out).items()}

    def value_and_grad(self, theta, lam, mu: float, scale=None):
        """((L, aux), grad) of the augmented Lagrangian at ``theta`` (aux: f, g, diverged,
        pinned as numpy values)."""
        n_dev = self.n_devices
        batch = self.batch
        group_rows = None
        if n_dev > 1:
            sharding = NamedSharding(self.mesh, P(BATCH_AXIS))
            if not isinstance(batch, ScenarioBatch):  # groups: pad each for the devices
                group_rows = tuple(int(b.x_ref.shape[0]) for b in batch)
                batch = tuple(jax.device_put(_pad_rows(b, -(-k // n_dev) * n_dev), sharding)
                              for b, k in zip(batch, group_rows))
            else:
                size = -(-self.cset.n_rows // n_dev) * n_dev
                batch = jax.device_put(_pad_rows(batch, size), sharding)
        fn = _al_value_and_grad(*self._static(), self.mesh, group_rows)
        scale = self.scale if scale is None else scale
        lam = jnp.asarray(np.asarray(lam, dtype=float).reshape(self.cset.size))
        (value, aux), grad = fn(jnp.asarray(theta, dtype=float), lam, jnp.asarray(float(mu)),
                                jnp.asarray(scale, dtype=float), self._base(), self.params,
                                self.sensor_params, batch)
        aux = {k: np.asarray(v) for k, v in jax.device_get(aux).items()}
        return (float(value), aux), np.asarray(grad)

    def describe(self) -> dict:
        """The problem for the provenance: batch size, constraints, hold windows."""
        return {"scenarios": len(self.labels), "constraints": list(self.cset.names),
                "limits": self.limits.to_dict(), "hold_window_s": self.hold_s,
                "initial_objective": self.initial_f, "devices": self.n_devices,
                "reference": {n: float(r) for n, r in zip(self.cset.names, self.reference)}}


__all__ = ["TuningProblem", "build_batch", "hold_seconds", "MIN_HOLD_S"]
