"""The validation gate: tuned gains are validated when they pass the acceptance spec.

*Validated* means what it means at the machine: every criterion of the acceptance spec
(:mod:`tuning.acceptance`; the bundled default ``data/acceptance.json``, see
``/docs/acceptance.md``) holds on held-out scenarios:

- payloads 0, 7.5, 22.5, 37.5 and 45 kg (between the tuning payloads, and both extremes),
- noise seeds the tuner never used (1000, 1001),
- each experiment's *full* length (fast-p2p, slow-p2p and the sine, whatever the tuner
  trained on: a regression on a move it did not see is still a regression),
- the valve bandwidth at nominal, -30 % and +30 % of the plant file's ``valve_hz`` (the valve
  is what the ARC design neglects),

on the truth plant (first-order valve, friction, sensor noise). Both gain sets meet the same
noise (common random numbers), so every comparison is paired. The criteria: no divergence;
standstill after every move (command std, p2 peak-to-peak, no oscillation flagged); chatter
and saturation relative to the initial gains; no regression of the settled max or RMS error
on any experiment and payload where the move is feasible; and an improvement of the
held-out objective (the tuning loss formula over the tuner's experiments) by the spec's
margin, so unchanged gains never validate.

The report carries the acceptance report (each criterion with its numbers), per
experiment the mean over its scenarios of the key numbers for both gain sets and their
relative changes, and the seal of what was judged (:mod:`hydroarc_jax.seal`: the gains, the
plant's values and structure, the acceptance spec, the reference gains, Ts, the package
version, the verdict), which every export checks.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Sequence

import jax
import numpy as np

from hydroarc_jax import jsonfiles, plant_files
from hydroarc_jax.experiments import EXPERIMENT_NAMES, experiment_order  # noqa: F401
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.seal import make_seal, plant_structure

from .acceptance import (AcceptanceReport, AcceptanceSpec, evaluate_acceptance,
                         feasibility_table, metric_rows)
from .config import HELDOUT_PAYLOADS_KG  # noqa: F401  (re-exported; held-out payloads)
from .loss import (TRUTH_CONFIG, LossWeights, aggregate, make_batch, per_scenario_loss,
                   scenario_metrics)

HELDOUT_SEED_BASE = 1000
DEFAULT_EXPERIMENTS = ("fast-p2p", "sine")  # the tuner's default training experiments


def heldout_seeds(n: int = 2) -> tuple:
    return tuple(HELDOUT_SEED_BASE + i for i in range(n))


@partial(jax.jit, static_argnames=("controller", "config", "Ts"))
def _metrics(controller, gains, model, batch, sensor_params, config, Ts):
    return scenario_metrics(controller, gains, model, batch, sensor_params, config,
                            checkpoint=False, Ts=Ts)


def _summary(m, losses, objective) -> dict:
    mean = lambda a: float(np.mean(np.asarray(a)))
    return {
        "mean_max_error_m": mean(m.max_error),
        "worst_max_error_m": float(np.max(m.max_error)),
        "mean_rms_error_m": mean(m.rms_error),
        "mean_max_error_settled_m": mean(m.max_error_settled),
        "mean_rms_error_settled_m": mean(m.rms_error_settled),
        # against the unfiltered xLd: shows what a slower reference filter (wf) costs
        "mean_max_error_ref_m": mean(m.max_error_ref),
        "mean_rms_error_ref_m": mean(m.rms_error_ref),
        "mean_du_rms_V": mean(m.du_rms),
        "max_saturation_fraction": float(np.max(m.saturation_fraction)),
        "worst_hold_u_std_V": float(np.max(m.hold_u_std)),
        "worst_hold_p2_pp_Pa": float(np.max(m.hold_p2_pp)),
        "worst_hold_osc_amp_V": float(np.max(m.hold_osc_amp)),
        "diverged": int(np.sum(np.asarray(m.diverged))),
        "scenarios": int(losses.shape[0]),
        "loss": float(aggregate(losses, objective)),
    }


def evaluate(controller: str, gains, params: PlantParams, experiments: Sequence[str],
             payloads_kg: Sequence[float], seeds: Sequence[int], duration: float | None = None,
             weights: LossWeights = LossWeights(), objective=("mean", 1.0),
             perturbations: Sequence[dict] = ({},), sensor_params: SensorParams = SensorParams(),
             config: PlantConfig = TRUTH_CONFIG, Ts: float = 1e-3, rows: list | None = None
             ) -> dict:
    """Summary numbers of ``gains`` per experiment over payloads x perturbations x seeds
    (``duration`` None: each experiment's full length). SI units in the key names.
    ``rows``: a list that receives one scenario row per rollout (for the acceptance)."""
    gains = type(gains)(*(np.asarray(v, dtype=float) for v in gains))
    out = {}
    for name in experiments:
        batch, labels = make_batch(params, [name], payloads_kg, seeds, perturbations, duration,
                                   Ts)
        m = _metrics(controller, gains, params, batch, sensor_params, config, Ts)
        losses = per_scenario_loss(m, batch.truth.Ps, weights)
        out[name] = _summary(m, losses, objective)
        if rows is not None:
            rows.extend(metric_rows(m, labels))
    return out


@dataclass
class ValidationReport:
    """Outcome of :func:`validate`; ``to_dict()`` is what ``validation.json`` holds (and the
    ``validation`` block of gains.json). ``acceptance`` is the acceptance report's dict."""

    validated: bool
    reasons: list
    loss_tuned: float
    loss_initial: float
    tuned: dict
    initial: dict
    change: dict  # per experiment: relative change (tuned / initial - 1) of the key numbers
    settings: dict = field(default_factory=dict)
    acceptance: dict = field(default_factory=dict)
    #: the fingerprint of what was judged (:func:`hydroarc_jax.seal.make_seal`): every
    #: export recomputes it and refuses gains whose seal does not match
    seal: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return jsonfiles.to_jsonable(asdict(self), nonfinite_as_null=True)  # NaN -> null


def _rel(a, b):
    return float(a / b - 1.0) if b > 0 else float("nan")


def _union(first, extra):
    out = list(first)
    for x in extra:
        if x not in out:
            out.append(x)
    return out


def resolve_acceptance(acceptance) -> AcceptanceSpec:
    """An AcceptanceSpec, a spec file path, or None (the bundled default)."""
    if isinstance(acceptance, AcceptanceSpec):
        return acceptance
    return AcceptanceSpec.load(acceptance)


def validate(controller: str, tuned_gains, initial_gains, params: PlantParams | None = None,
             experiments: Sequence[str] = DEFAULT_EXPERIMENTS,
             payloads_kg: Sequence[float] = HELDOUT_PAYLOADS_KG,
             seeds: Sequence[int] = heldout_seeds(2), duration: float | None = None,
             weights: LossWeights = LossWeights(), objective=("mean", 1.0),
             sensor_params: SensorParams = SensorParams(),
             config: PlantConfig = TRUTH_CONFIG, Ts: float = 1e-3, *,
             acceptance: AcceptanceSpec | str | Path | None = None,
             reference_controller: str | None = None) -> ValidationReport:
    """Judge ``tuned_gains`` against ``initial_gains`` on held-out scenarios (see the module
    docstring).

    The scenarios are the acceptance spec's plus any the arguments add: experiments,
    payloads and seeds are the union of the spec's and the given ones; the perturbations
    are the spec's; ``duration`` None takes the spec's (null: full length), a number cuts
    every experiment (the ``coverage_length`` criterion fails if that is shorter than the spec
    asks). The held-out objective is the tuning loss (``weights``, ``objective``) averaged
    over ``experiments`` (the tuner's); it must improve by the spec's margin.
    ``acceptance``: an :class:`AcceptanceSpec`, a spec file, or None for the bundled default.
    ``reference_controller``: the controller ``initial_gains`` are for (default:
    ``controller``): tuned ARC1-V gains can be judged against the ARC1 gains a machine runs.
    """
    params = params if params is not None else plant_files.load_params()
    spec = resolve_acceptance(acceptance)
    sc = spec.scenarios
    exps = _union(sc.experiments, experiments)
    exps.sort(key=experiment_order)
    pays = sorted({float(p) for p in _union(sc.payloads_kg, payloads_kg)})
    seeds_all = _union([int(s) for s in sc.seeds], [int(s) for s in seeds])
    perts = sc.perturbation_dicts()
    dur = duration if duration is not None else sc.duration_s
    kw = dict(params=params, experiments=exps, payloads_kg=pays, seeds=seeds_all,
              duration=dur, weights=weights, objective=objective, perturbations=perts,
              sensor_params=sensor_params, config=config, Ts=Ts)
    rows_t, rows_i = [], []
    tuned = evaluate(controller, tuned_gains, rows=rows_t, **kw)
    initial = evaluate(reference_controller or controller, initial_gains, rows=rows_i, **kw)
    obj_exps = [e for e in experiments] or exps
    loss_t = float(np.mean([tuned[e]["loss"] for e in obj_exps]))
    loss_i = float(np.mean([initial[e]["loss"] for e in obj_exps]))
    feas = feasibility_table(exps, pays, params, spec.force_margin, Ts)
    report: AcceptanceReport = evaluate_acceptance(
        spec, rows_t, rows_i, params, loss_tuned=loss_t, loss_initial=loss_i,
        duration_s=dur, feasibility=feas, Ts=Ts)
    change = {e: {k: _rel(tuned[e][k], initial[e][k])
                  for k in ("mean_max_error_m", "mean_rms_error_m", "mean_max_error_settled_m",
                            "mean_rms_error_settled_m", "mean_max_error_ref_m",
                            "mean_du_rms_V", "loss")}
              for e in exps}
    settings = {"experiments": exps, "objective_experiments": list(obj_exps),
                "payloads_kg": pays, "seeds": seeds_all,
                "perturbations": perts, "duration_s": dur if dur is not None else "full",
                "plant": "truth plant: first-order valve (valve_hz perturbed as listed), "
                         "friction, sensor noise",
                "acceptance": spec.source}
    acceptance_doc = report.to_dict()
    sealed = make_seal(controller, tuned_gains, params,
                       plant_structure(config.valve_order, config.n_substeps),
                       acceptance_doc.get("spec"), initial_gains, Ts, bool(report.passed))
    return ValidationReport(validated=bool(report.passed), reasons=report.reasons(),
                            loss_tuned=loss_t, loss_initial=loss_i, tuned=tuned,
                            initial=initial, change=change, settings=settings,
                            acceptance=acceptance_doc, seal=sealed)
