"""The tuning loss: closed-loop rollouts of one controller over a batch of scenarios.

A *scenario* is one rollout of the full truth plant (the plant file's first-order valve,
saturation, friction, sensor noise; built by :mod:`hydroarc_jax.scenarios`): an experiment's reference (cut to the tuning horizon), a payload, a
plant-parameter perturbation and a noise seed. The batch is the outer product

    experiments x payloads x perturbations x noise seeds

flattened into one leading axis and vmapped, so one XLA program evaluates all of it. The noise
of a seed is the same array in every iteration and for every gain set (common random
numbers): the loss is a deterministic function of the gains, and differences between two gain
sets are not drowned in sampling noise.

Per scenario s (errors x - x1d on the true position, in mm, from the rollout's settle window
on: ``max_error_settled``/``rms_error_settled``, so the position noise of sample 0 that Lemma 2
starts the filter on is not counted as a tracking error; ``LossWeights(settled=False)`` gives
the raw whole-run errors; u in V)::

    l_s = w_rms * rms_e / 1 mm + w_max * max_e / 1 mm          tracking
        + w_chatter * du_rms / 1 V                               chatter: RMS of u_V[k]-u_V[k-1]
        + w_sat * saturation_fraction                            share of samples at +-u_max
        + w_pressure * [relu(p_floor - p_min) + relu(p_max - Ps)] / 1 MPa
        + w_diverged * diverged
        + w_ref * rms_e_ref / 1 mm                                 error against the raw xLd
                                                                   (default 0; see --tune-wf)

and the batch loss is an objective over the l_s: ``mean``, ``worst`` (max) or ``cvar:a``
(the mean of the worst ceil(a N) scenarios, a risk-averse compromise).

Every term is finite for every gain set: the rollout freezes a diverged state, so a diverged
scenario keeps finite metrics and pays ``w_diverged``. The saturation and divergence terms are
counts, so their gradient is zero (they act on the value: the line search, the validation gate
and the derivative-free baselines); saturation acts on the gradient through the tracking error
it causes. ``max_e`` and ``p_min``/``p_max`` are max/min reductions: their gradient is the one
of the active sample (a subgradient), which Adam handles well. A gradient can still be NaN when
a rollout diverges (0 * inf in the backward pass of a blown-up step); the optimiser loop detects
that and never applies it (see ``tuning.tune``).
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.rollout import Metrics
from hydroarc_jax.scenarios import (  # noqa: F401  (re-exported: the tuner's batch vocabulary)
    ScenarioBatch, expand_perturbation, make_batch, perturbable_fields, scenario_metrics,
)
from hydroarc_jax.scenarios import perturbation_set as _perturbation_set

from .objective import LossWeights, parse_objective  # noqa: F401  (re-exported)

#: The truth plant of the tuning loop: the plant file's first-order valve (its bandwidth
#: ``valve_hz`` is a field of PlantParams), which the ARC design ignores.
TRUTH_CONFIG = PlantConfig(valve_order=1)

#: Default perturbations of the plant: nominal, and both loop-gain extremes. beta_e and the
#: flow gains scale the flow-to-pressure gain (theta3) in the same direction, so "all low" and
#: "all high" bracket the loop gain the controller meets (beta_e +-20 %, kq +-5 %).
DEFAULT_PERTURBATION = {"beta_e": 0.20, "kq": 0.05}


def perturbation_set(relative: dict | None) -> list[dict]:
    """Nominal plus the all-low and all-high corners (None: :data:`DEFAULT_PERTURBATION`)."""
    return _perturbation_set(DEFAULT_PERTURBATION if relative is None else relative)


def per_scenario_loss(m: Metrics, supply_pa, w: LossWeights = LossWeights()):
    """l_s of the module docstring, from the metrics (any shape)."""
    relu = lambda z: jnp.maximum(z, 0.0)
    p_min = jnp.minimum(m.p1_min, m.p2_min)
    p_max = jnp.maximum(m.p1_max, m.p2_max)
    pressure = (relu(w.p_floor - p_min) + relu(p_max - supply_pa)) / 1e6
    rms_e, max_e = ((m.rms_error_settled, m.max_error_settled) if w.settled
                    else (m.rms_error, m.max_error))
    return (w.rms * rms_e * 1e3 + w.max * max_e * 1e3
            + w.chatter * m.du_rms + w.saturation * m.saturation_fraction
            + w.pressure * pressure + w.diverged * m.diverged.astype(float)
            + w.ref_rms * m.rms_error_ref * 1e3)


def aggregate(losses, objective=("mean", 1.0)):
    """Combine per-scenario losses (N,) into the batch objective."""
    kind, alpha = objective
    if kind == "mean":
        return jnp.mean(losses)
    if kind == "worst":
        return jnp.max(losses)
    k = max(1, int(math.ceil(alpha * losses.shape[0])))
    return jnp.mean(jnp.sort(losses)[-k:])


def batch_loss(controller: str, gains, model: PlantParams, batch: ScenarioBatch,
               weights: LossWeights = LossWeights(), objective=("mean", 1.0),
               sensor_params: SensorParams = SensorParams(), config: PlantConfig = TRUTH_CONFIG,
               checkpoint: bool = True, Ts: float = 1e-3):
    """(objective value, (per-scenario losses, metrics)). Traceable and differentiable in
    ``gains``; jit it with the batch as an argument (not a closure) to keep compiles small."""
    m = scenario_metrics(controller, gains, model, batch, sensor_params, config,
                         checkpoint=checkpoint, Ts=Ts)
    losses = per_scenario_loss(m, batch.truth.Ps, weights)
    return aggregate(losses, objective), (losses, m)
