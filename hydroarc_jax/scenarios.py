"""One scenario-batch API: a batch of closed-loop scenarios and its batched rollout.

A *scenario* is one rollout of the truth plant: an experiment's reference (cut to a horizon),
a payload, a plant-parameter perturbation and a noise seed. :func:`make_batch` builds the
outer product

    experiments x payloads x perturbations x noise seeds

as one stacked pytree (:class:`ScenarioBatch`, leading axis N), and :func:`scenario_metrics`
runs a controller over every row with ``vmap``; :func:`sharded_scenario_metrics` splits the
rows over the local devices (:mod:`hydroarc_jax.parallel`). Simulation batches, the tuning
loss, validation, the sweep and the benchmarks all build their scenarios here.

The noise of a seed is the same array in every scenario that uses the seed and for every
gain set (common random numbers), so differences between two gain sets are paired.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from . import plant, sensors
from .controllers import make_controller
from .experiments import get_experiment
from .params import NUMERIC_FIELDS, PERTURB_ALIASES, PlantParams, SensorParams, perturbable_fields  # noqa: F401
from .plant import PlantConfig
from .rollout import Metrics, rollout


class ScenarioBatch(NamedTuple):
    """Stacked scenario inputs, leading axis N (a pytree: pass it to jit as an argument)."""

    truth: PlantParams  # each field (N,)
    state0: jnp.ndarray  # (N, 6)
    x_ref: jnp.ndarray  # (N, T)
    noise: jnp.ndarray  # (N, T, 4)


def expand_perturbation(multipliers: dict) -> dict:
    """{'kq': 1.05, 'beta_e': 0.8} -> {'kq1': 1.05, 'kq2': 1.05, 'beta_e': 0.8}."""
    out = {}
    for name, m in multipliers.items():
        for field in PERTURB_ALIASES.get(name, (name,)):
            out[field] = float(m)
    return out


def perturbation_set(relative: dict) -> list[dict]:
    """Nominal plus the all-low and all-high corners of ``{field: relative half-width}``
    (``{}``: nominal only)."""
    if not relative:
        return [{}]
    low = {k: 1.0 - float(v) for k, v in relative.items()}
    high = {k: 1.0 + float(v) for k, v in relative.items()}
    return [{}, low, high]


def make_batch(params: PlantParams, experiments: Sequence[str], payloads_kg: Sequence[float],
               seeds: Sequence[int], perturbations: Sequence[dict] = ({},),
               horizon_s: float | None = None, Ts: float = 1e-3):
    """Build the stacked batch and a list of per-scenario labels (same order: experiment,
    then payload, then perturbation, then seed; the seed varies fastest).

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
            for pert in perturbations:
                mult = expand_perturbation(pert)
                truth = params._replace(payload_kg=float(pay),
                                        **{k: getattr(params, k) * m for k, m in mult.items()})
                s0 = np.asarray(plant.initial_state(truth, x0=x0s[ei]))
                for seed in seeds:
                    rows.append((truth, s0, refs[ei], noise_by_seed[int(seed)]))
                    labels.append({"experiment": name, "payload_kg": float(pay),
                                   "perturbation": dict(pert), "seed": int(seed)})
    truth = params._replace(  # the axis (static structure) is the base plant's
        **{f: jnp.asarray([float(getattr(r[0], f)) for r in rows]) for f in NUMERIC_FIELDS})
    batch = ScenarioBatch(truth=truth, state0=jnp.asarray(np.stack([r[1] for r in rows])),
                          x_ref=jnp.asarray(np.stack([r[2] for r in rows])),
                          noise=jnp.asarray(np.stack([r[3] for r in rows])))
    return batch, labels


def scenario_metrics(controller: str, gains, model: PlantParams, batch: ScenarioBatch,
                     sensor_params: SensorParams = SensorParams(),
                     config: PlantConfig = PlantConfig(), checkpoint: bool = False,
                     Ts: float = 1e-3, spectrum: bool | None = None) -> Metrics:
    """Metrics of every scenario (fields of shape (N,)). Traceable: jit/grad/vmap the caller.

    ``model`` is the nominal plant the controller is built on; each scenario's truth plant
    is the batch's. ``checkpoint`` rematerialises the scan body in reverse mode (tuning).
    ``spectrum``: run the rollout's oscillation detector (None: the rollout's default, on
    unless ``checkpoint``; about 20 % of a forward pass). Each scenario's hold window is
    the rollout's default for its reference (the standstill after the move).
    """
    ctrl = make_controller(controller, gains, model, Ts=Ts)

    def one(truth, s0, x_ref, noise):
        return rollout(ctrl, truth, s0, x_ref, noise, sensor_params, config, record=False,
                       checkpoint=checkpoint, spectrum=spectrum)[1]

    return jax.vmap(one)(batch.truth, batch.state0, batch.x_ref, batch.noise)
