"""The tuning loss: closed-loop rollouts of one controller over a batch of scenarios.

A *scenario* is one rollout of the full truth plant (first-order 10 Hz valve, saturation,
friction, sensor noise): an experiment's reference (cut to the tuning horizon), a payload, a
plant-parameter perturbation and a noise seed. The batch is the outer product

    experiments x payloads x perturbations x noise seeds

flattened into one leading axis and vmapped, so one XLA program evaluates all of it. The noise
of a seed is the same array in every iteration and for every gain set (common random
numbers): the loss is a deterministic function of the gains, and differences between two gain
sets are not drowned in sampling noise.

Per scenario s (errors x - x1d on the true position, in mm; u in V)::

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
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hydroarc_jax import plant, sensors
from hydroarc_jax.controllers import make_controller
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.rollout import Metrics, rollout

#: The truth plant of the tuning loop: the 10 Hz first-order valve the design ignores.
TRUTH_CONFIG = PlantConfig(valve_order=1)

#: Default perturbations of the plant: nominal, and both loop-gain extremes. beta_e and the
#: flow gains scale the flow-to-pressure gain (theta3) in the same direction, so "all low" and
#: "all high" bracket the loop gain the controller meets (beta_e +-20 %, kq +-5 %).
DEFAULT_PERTURBATION = {"beta_e": 0.20, "kq": 0.05}

#: Pseudo-fields of a perturbation that expand to several plant fields.
_PERTURB_ALIASES = {"kq": ("kq1", "kq2")}


class LossWeights(NamedTuple):
    """Weights of the per-scenario loss terms (see the module docstring for the formula)."""

    rms: float = 1.0  # per mm RMS tracking error
    max: float = 1.0  # per mm max tracking error
    chatter: float = 0.2  # per V RMS of the command increments
    saturation: float = 2.0  # per unit share of samples at the valve limit
    pressure: float = 1.0  # per MPa below the floor or above supply
    diverged: float = 10.0  # per diverged scenario
    ref_rms: float = 0.0  # per mm RMS error against the unfiltered xLd (set it when tuning wf)
    p_floor: float = 1.0e5  # Pa: pressures below this count as cavitation risk


class ScenarioBatch(NamedTuple):
    """Stacked scenario inputs, leading axis N (a pytree: passed to jit as arguments)."""

    truth: PlantParams  # each field (N,)
    state0: jnp.ndarray  # (N, 6)
    x_ref: jnp.ndarray  # (N, T)
    noise: jnp.ndarray  # (N, T, 4)


def expand_perturbation(multipliers: dict) -> dict:
    """{'kq': 1.05, 'beta_e': 0.8} -> {'kq1': 1.05, 'kq2': 1.05, 'beta_e': 0.8}."""
    out = {}
    for name, m in multipliers.items():
        for field in _PERTURB_ALIASES.get(name, (name,)):
            out[field] = float(m)
    return out


def perturbation_set(relative: dict | None) -> list[dict]:
    """Nominal plus the all-low and all-high corners of ``{field: relative half-width}``."""
    relative = DEFAULT_PERTURBATION if relative is None else relative
    if not relative:
        return [{}]
    low = {k: 1.0 - float(v) for k, v in relative.items()}
    high = {k: 1.0 + float(v) for k, v in relative.items()}
    return [{}, low, high]


def perturbable_fields() -> tuple:
    return tuple(PlantParams._fields) + tuple(_PERTURB_ALIASES)


def make_batch(params: PlantParams, experiments: Sequence[str], payloads_kg: Sequence[float],
               seeds: Sequence[int], perturbations: Sequence[dict] = ({},),
               horizon_s: float | None = None, Ts: float = 1e-3):
    """Build the stacked batch and a list of per-scenario labels (same order).

    ``horizon_s`` cuts every experiment to its first ``horizon_s`` seconds (None: each
    experiment's full length, which then must be equal across experiments).
    """
    refs, x0s = [], []
    for name in experiments:
        exp = get_experiment(name)
        refs.append(np.asarray(exp.x_ref(Ts, horizon_s)))
        x0s.append(exp.x0)
    lengths = {r.shape[0] for r in refs}
    if len(lengths) != 1:
        raise ValueError(f"experiments of different lengths {sorted(lengths)} in one batch: "
                         "give a common horizon")
    T = lengths.pop()
    noise_by_seed = {int(s): np.asarray(sensors.make_noise(jax.random.PRNGKey(int(s)), T))
                     for s in seeds}
    rows, labels = [], []
    for ei, name in enumerate(experiments):
        for pay in payloads_kg:
            for pi, pert in enumerate(perturbations):
                mult = expand_perturbation(pert)
                truth = params._replace(payload_kg=float(pay),
                                        **{k: getattr(params, k) * m for k, m in mult.items()})
                s0 = np.asarray(plant.initial_state(truth, x0=x0s[ei]))
                for seed in seeds:
                    rows.append((truth, s0, refs[ei], noise_by_seed[int(seed)]))
                    labels.append({"experiment": name, "payload_kg": float(pay),
                                   "perturbation": dict(pert), "seed": int(seed)})
    truth = PlantParams(*(jnp.asarray([float(getattr(r[0], f)) for r in rows])
                          for f in PlantParams._fields))
    batch = ScenarioBatch(truth=truth, state0=jnp.asarray(np.stack([r[1] for r in rows])),
                          x_ref=jnp.asarray(np.stack([r[2] for r in rows])),
                          noise=jnp.asarray(np.stack([r[3] for r in rows])))
    return batch, labels


def scenario_metrics(controller: str, gains, model: PlantParams, batch: ScenarioBatch,
                     sensor_params: SensorParams = SensorParams(),
                     config: PlantConfig = TRUTH_CONFIG, checkpoint: bool = True,
                     Ts: float = 1e-3) -> Metrics:
    """Metrics of every scenario (fields of shape (N,)). Traceable: jit/grad the caller."""
    ctrl = make_controller(controller, gains, model, Ts=Ts)

    def one(truth, s0, x_ref, noise):
        return rollout(ctrl, truth, s0, x_ref, noise, sensor_params, config, record=False,
                       checkpoint=checkpoint)[1]

    return jax.vmap(one)(batch.truth, batch.state0, batch.x_ref, batch.noise)


def per_scenario_loss(m: Metrics, supply_pa, w: LossWeights = LossWeights()):
    """l_s of the module docstring, from the metrics (any shape)."""
    relu = lambda z: jnp.maximum(z, 0.0)
    p_min = jnp.minimum(m.p1_min, m.p2_min)
    p_max = jnp.maximum(m.p1_max, m.p2_max)
    pressure = (relu(w.p_floor - p_min) + relu(p_max - supply_pa)) / 1e6
    return (w.rms * m.rms_error * 1e3 + w.max * m.max_error * 1e3
            + w.chatter * m.du_rms + w.saturation * m.saturation_fraction
            + w.pressure * pressure + w.diverged * m.diverged.astype(float)
            + w.ref_rms * m.rms_error_ref * 1e3)


def parse_objective(text: str):
    """'mean' | 'worst' | 'cvar:ALPHA' (0 < ALPHA <= 1) -> (kind, alpha). ValueError if bad."""
    text = text.strip().lower()
    if text in ("mean", "worst"):
        return (text, 1.0)
    if text.startswith("cvar:"):
        try:
            alpha = float(text[5:])
        except ValueError:
            alpha = float("nan")
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"cvar level must be in (0, 1], got {text[5:]!r}")
        return ("cvar", alpha)
    raise ValueError(f"unknown objective {text!r}; valid: mean, worst, cvar:ALPHA")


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
    m = scenario_metrics(controller, gains, model, batch, sensor_params, config, checkpoint, Ts)
    losses = per_scenario_loss(m, batch.truth.Ps, weights)
    return aggregate(losses, objective), (losses, m)
