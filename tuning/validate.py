"""The validation gate: tuned gains against the initial gains on held-out scenarios.

Held-out means scenarios the tuner never saw: payloads between the tuning payloads (7.5, 22.5,
37.5 kg by default), noise seeds outside the tuning seeds (1000, 1001, ...), and each
experiment's *full* length (the tuner may have seen only its first seconds), on the nominal
truth plant (10 Hz valve, friction, noise). Both gain sets meet the same noise (common random
numbers), so the comparison is paired.

The gains are *validated* when

1. no held-out rollout with the tuned gains diverged, and
2. the held-out loss (the tuning loss formula, the objective applied per experiment and averaged
   over experiments) is not larger than with the initial gains.

The report carries the numbers behind the decision: per experiment the mean over scenarios of
the max and RMS tracking error, the chatter, the saturation share, the diverged count and the
loss, for both gain sets, and the relative changes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import partial
from typing import Sequence

import jax
import numpy as np

from hydroarc_jax import io
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig

from .loss import (TRUTH_CONFIG, LossWeights, aggregate, make_batch, per_scenario_loss,
                   scenario_metrics)

HELDOUT_PAYLOADS_KG = (7.5, 22.5, 37.5)
HELDOUT_SEED_BASE = 1000
DEFAULT_EXPERIMENTS = ("fast-p2p", "sine")


def heldout_seeds(n: int = 2) -> tuple:
    return tuple(HELDOUT_SEED_BASE + i for i in range(n))


@partial(jax.jit, static_argnames=("controller", "config", "Ts"))
def _metrics(controller, gains, model, batch, sensor_params, config, Ts):
    return scenario_metrics(controller, gains, model, batch, sensor_params, config,
                            checkpoint=False, Ts=Ts)


def evaluate(controller: str, gains, params: PlantParams, experiments: Sequence[str],
             payloads_kg: Sequence[float], seeds: Sequence[int], duration: float | None = None,
             weights: LossWeights = LossWeights(), objective=("mean", 1.0),
             perturbations: Sequence[dict] = ({},), sensor_params: SensorParams = SensorParams(),
             config: PlantConfig = TRUTH_CONFIG, Ts: float = 1e-3) -> dict:
    """Summary numbers of ``gains`` per experiment over payloads x perturbations x seeds
    (``duration`` None: each experiment's full length). SI units in the key names."""
    gains = type(gains)(*(np.asarray(v, dtype=float) for v in gains))
    out = {}
    for name in experiments:
        batch, _ = make_batch(params, [name], payloads_kg, seeds, perturbations, duration, Ts)
        m = _metrics(controller, gains, params, batch, sensor_params, config, Ts)
        losses = per_scenario_loss(m, batch.truth.Ps, weights)
        out[name] = {
            "mean_max_error_m": float(np.mean(m.max_error)),
            "worst_max_error_m": float(np.max(m.max_error)),
            "mean_rms_error_m": float(np.mean(m.rms_error)),
            # against the unfiltered xLd: shows what a slower reference filter (wf) costs
            "mean_max_error_ref_m": float(np.mean(m.max_error_ref)),
            "mean_rms_error_ref_m": float(np.mean(m.rms_error_ref)),
            "mean_du_rms_V": float(np.mean(m.du_rms)),
            "max_saturation_fraction": float(np.max(m.saturation_fraction)),
            "diverged": int(np.sum(np.asarray(m.diverged))),
            "scenarios": int(losses.shape[0]),
            "loss": float(aggregate(losses, objective)),
        }
    return out


@dataclass
class ValidationReport:
    """Outcome of :func:`validate`; ``to_dict()`` is what ``validation.json`` holds."""

    validated: bool
    reasons: list
    loss_tuned: float
    loss_initial: float
    tuned: dict
    initial: dict
    change: dict  # per experiment: relative change (tuned / initial - 1) of the key numbers
    settings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def _rel(a, b):
    return float(a / b - 1.0) if b > 0 else float("nan")


def validate(controller: str, tuned_gains, initial_gains, params: PlantParams | None = None,
             experiments: Sequence[str] = DEFAULT_EXPERIMENTS,
             payloads_kg: Sequence[float] = HELDOUT_PAYLOADS_KG,
             seeds: Sequence[int] = heldout_seeds(2), duration: float | None = None,
             weights: LossWeights = LossWeights(), objective=("mean", 1.0),
             sensor_params: SensorParams = SensorParams(),
             config: PlantConfig = TRUTH_CONFIG, Ts: float = 1e-3) -> ValidationReport:
    """Compare ``tuned_gains`` with ``initial_gains`` on held-out scenarios (see the module
    docstring for what is held out and when gains are validated)."""
    params = params if params is not None else io.load_params()
    kw = dict(params=params, experiments=experiments, payloads_kg=payloads_kg, seeds=seeds,
              duration=duration, weights=weights, objective=objective,
              sensor_params=sensor_params, config=config, Ts=Ts)
    tuned = evaluate(controller, tuned_gains, **kw)
    initial = evaluate(controller, initial_gains, **kw)
    loss_t = float(np.mean([tuned[e]["loss"] for e in experiments]))
    loss_i = float(np.mean([initial[e]["loss"] for e in experiments]))
    reasons = []
    n_div = sum(tuned[e]["diverged"] for e in experiments)
    if n_div:
        reasons.append(f"{n_div} held-out rollout(s) diverged with the tuned gains")
    if not loss_t <= loss_i:
        reasons.append(f"held-out loss is worse with the tuned gains ({loss_t:.4g} > "
                       f"initial {loss_i:.4g})")
    change = {e: {k: _rel(tuned[e][k], initial[e][k])
                  for k in ("mean_max_error_m", "mean_rms_error_m", "mean_max_error_ref_m",
                            "mean_du_rms_V", "loss")}
              for e in experiments}
    settings = {"experiments": list(experiments), "payloads_kg": [float(p) for p in payloads_kg],
                "seeds": [int(s) for s in seeds],
                "duration_s": duration if duration is not None else "full",
                "plant": "nominal truth plant: first-order valve, friction, sensor noise"}
    return ValidationReport(validated=not reasons, reasons=reasons, loss_tuned=loss_t,
                            loss_initial=loss_i, tuned=tuned, initial=initial, change=change,
                            settings=settings)
