"""Tuning of controller gains: constrained search over the vmapped closed-loop rollout.

:func:`run_tuning` is the entry point (``hydroarc tune`` calls it). It takes frozen config
objects (:mod:`tuning.config`): a :class:`ScenarioConfig` (the training batch), an
:class:`OptimiserConfig` (method, budget, objective, constraint limits), a
:class:`CheckpointConfig` and a :class:`ValidationConfig`. :func:`tune` is the keyword
interface of earlier releases, a thin layer over it.

The problem (:mod:`tuning.problem`): minimise the objective of :mod:`tuning.loss` over the
training batch subject to the limits of :mod:`tuning.constraints` (standstill quietness in
the hold windows, chatter, saturation and per-payload errors relative to the initial
gains), on ``theta = log(gains)`` inside the log box of :mod:`tuning.gain_space`.

Methods:

- ``adam``: optax ``chain(clip_by_global_norm, adam)`` on the gradient of an augmented
  Lagrangian (:func:`adam_search`). A non-finite loss or gradient is *never* shown to the
  optimiser (its moments would become NaN for good): the step that led there is halved
  (theta goes back half-way towards the previous point, the step scale halves, Adam's state
  is untouched) and the iteration is counted as skipped. Every ``al_every`` steps the
  multipliers are updated (``lam <- max(0, lam + mu g)``, ``mu`` grown while the violation
  does not shrink).
- ``cma``: pycma's CMA-ES with ``ConstrainedFitnessAL``, the population evaluated as one
  vmapped, device-sharded batch (:mod:`tuning.cma_search`).
- ``hybrid``: CMA-ES, then ``polish_iterations`` Adam steps from its best feasible point.

Every method returns its best *evaluated* point, feasible first: the lowest objective among
the points that met every limit, or the smallest violation if none did.

Checkpoints (``CheckpointConfig.out_dir/checkpoint.json``, ours, JSON, versioned, written
atomically) and exact resume for every method: Adam's state is stored as numbers (theta,
optax state, step scale, multipliers, best point, history); CMA-ES is replayed from its seed
and the stored generations (see :mod:`tuning.cma_search`). A resumed run ends bit for bit
where an uninterrupted one ends. The settings are fingerprinted: a resume with other settings
is refused (a larger ``iterations`` / ``polish_iterations`` is allowed, to extend a run).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

import hydroarc_jax
from hydroarc_jax import gains_files, jsonfiles, plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.controllers.registry import get_gain
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.simulate import describe_setup

from .cma_search import cma_search, coordinate_stds
from .config import (CHECKPOINT_FILE, CheckpointConfig, OptimiserConfig, ScenarioConfig,
                     TuningError, ValidationConfig, corners)
from .constraints import ALState, Limits, al_update, better, violation
from .gain_space import GainSpace, gains_from_theta
from .loss import DEFAULT_PERTURBATION, TRUTH_CONFIG, LossWeights, batch_loss, parse_objective
from .problem import TuningProblem
from .validate import ValidationReport, heldout_seeds
from .validate import validate as run_validation

DEFAULT_PAYLOADS_KG = (0.0, 15.0, 30.0, 45.0)
CHECKPOINT_FORMAT = "hydroarc.tune_checkpoint"
CHECKPOINT_VERSION = 2
HISTORY_COLUMNS = ("iteration", "phase", "loss", "objective", "violation", "best_loss",
                   "best_violation", "grad_norm", "nan_fraction", "diverged_fraction",
                   "pinned_fraction", "step_scale", "skipped", "mu")
#: Settings that may grow on resume (extend a run) without changing the fingerprint.
EXTENSIBLE = ("iterations", "polish_iterations", "checkpoint_every")


@dataclass
class TuneResult:
    """What :func:`run_tuning` returns. ``gains`` are ready for
    :func:`hydroarc_jax.gains_files.save_gains`."""

    controller: str
    gains: object
    initial_gains: object
    tuned: dict  # {name: value} of the tuned gains
    initial: dict
    history: list  # one dict per iteration / generation
    initial_loss: float  # training objective of the initial gains
    final_loss: float  # training objective of the returned gains
    best_iteration: int
    validation: ValidationReport | None
    provenance: dict
    settings: dict = field(default_factory=dict)
    method: str = "adam"
    constraints: dict = field(default_factory=dict)  # {name: g} at the returned gains (training)
    wall_s: float = float("nan")
    #: the gains the gate and the relative limits compared with (``initial_gains`` unless
    #: ``ValidationConfig.reference_gains`` named others), resolved once by the run
    reference_gains: object = None
    #: the controller ``reference_gains`` are for (another one than ``controller`` when the
    #: machine runs another controller than the one tuned)
    reference_controller: str = ""
    #: {name: g} of the start on the training batch (the same limits)
    initial_constraints: dict = field(default_factory=dict)
    #: training objective of the reference gains (the start's when no reference was given)
    reference_loss: float = float("nan")
    scenario_count: int = 0  # rollouts in the training batch
    kept_start: bool = False  # no evaluated point beat the start (feasible first)
    #: where the search started: "the initial gains" or the candidate start it chose
    search_start: str = "the initial gains"

    @property
    def validated(self) -> bool:
        return bool(self.validation is not None and self.validation.validated)

    @property
    def feasible(self) -> bool:
        """The returned gains met every training limit."""
        return violation(list(self.constraints.values())) <= 0.0


def _change(new, old) -> str:
    return f"{100.0 * (new / old - 1.0):+.1f} %" if old and math.isfinite(old) else "n/a"


def summary_lines(result: TuneResult, worst: int = 3) -> list:
    """The run's outcome as three lines, each saying what its number is: the training
    objective (what the search minimised, on its training batch), the training feasibility
    (each training limit's margin ``g = statistic / limit - 1``, met when <= 0) and the
    acceptance gate's held-out objective and verdict (what validates). ``hydroarc tune``,
    the pipeline's log and its report print these same lines."""
    r = result
    ref_same = r.provenance.get("reference_gains") in (None, "the initial gains")
    obj = (f"training objective (minimised by the search over its {r.scenario_count} "
           f"training rollouts): start {r.initial_loss:.4g} -> tuned {r.final_loss:.4g} "
           f"({_change(r.final_loss, r.initial_loss)})")
    if not ref_same and math.isfinite(r.reference_loss):
        obj += f"; reference {r.reference_loss:.4g}"
    if r.kept_start:
        obj += "; the start was kept (no evaluated point beat it, feasible first)"
    g = r.constraints
    met = sum(1 for v in g.values() if v <= 0.0)
    bad = sorted(((v, n) for n, v in g.items() if not v <= 0.0), reverse=True)
    top = max(g.items(), key=lambda kv: kv[1] if math.isfinite(kv[1]) else math.inf,
              default=None)
    feas = (f"training feasibility (training limits, margin g = statistic / limit - 1, met "
            f"when g <= 0): {met} of {len(g)} met")
    if top is not None:
        feas += f", largest g {top[1]:+.3f} at {top[0]}"
    if bad:
        feas += "; exceeded: " + ", ".join(f"{n} {v:+.3f}" for v, n in bad[:worst])
        if len(bad) > worst:
            feas += f" and {len(bad) - worst} more"
    v = r.validation
    if v is None:
        held = "held-out objective: not judged (the acceptance gate was skipped)"
    else:
        summ = (v.acceptance or {}).get("summary", {})
        failed = sum(s["failed"] for s in summ.values())
        checked = sum(s["checked"] for s in summ.values())
        held = (f"held-out objective (the acceptance gate's scenarios, unseen seeds; judged "
                f"against the reference): reference {v.loss_initial:.4g} -> tuned "
                f"{v.loss_tuned:.4g} ({_change(v.loss_tuned, v.loss_initial)}); validated: "
                f"{'yes' if v.validated else 'no'} ({checked - failed} of {checked} "
                "criteria pass)")
    return [obj, feas, held]


# -- helpers -------------------------------------------------------------------------------

def _fingerprint(settings: dict) -> str:
    keep = {k: v for k, v in settings.items() if k not in EXTENSIBLE}
    if isinstance(keep.get("optimiser"), dict):
        keep["optimiser"] = {k: v for k, v in keep["optimiser"].items() if k not in EXTENSIBLE}
    return jsonfiles.sha256_bytes(json.dumps(keep, sort_keys=True, default=str).encode())


class Checkpointer:
    """One checkpoint file with a section per phase (``adam``, ``cma``, ``polish``).

    Fresh: an empty document is kept in memory and written on the first :meth:`save`.
    ``resume=True``: the file must exist, be a tuning checkpoint of this version, and carry
    the same fingerprint (ValueError otherwise)."""

    def __init__(self, path, fingerprint: str, settings: dict, resume: bool = False):
        self.path = Path(path)
        self.resuming = bool(resume)
        if resume:
            if not self.path.exists():
                raise ValueError(f"--resume: no checkpoint at {self.path}")
            # InputError: file, line, field
            doc = jsonfiles.read_json(self.path, "tuning checkpoint")
            if doc.get("format") != CHECKPOINT_FORMAT:
                raise ValueError(f"{self.path} is not a tuning checkpoint")
            if doc.get("version") != CHECKPOINT_VERSION:
                raise ValueError(f"{self.path} is a version {doc.get('version')} checkpoint; "
                                 f"this release resumes version {CHECKPOINT_VERSION} only")
            if not isinstance(doc.get("fingerprint"), str):
                raise InputError("has no 'fingerprint' (not written by this tuner, or edited); "
                                 "start without --resume", self.path, "fingerprint")
            if doc.get("fingerprint") != fingerprint:
                raise ValueError(f"{self.path} was written with other settings (plant, "
                                 "scenarios, gains, method, objective, limits or optimiser); "
                                 "resume only with the same ones")
            self.doc = doc
            self.doc["settings"] = settings
        else:
            self.doc = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                        "fingerprint": fingerprint, "settings": settings}

    def section(self, name: str):
        return self.doc.get(name)

    def drop(self, name: str):
        self.doc.pop(name, None)

    def save(self, name: str, data: dict):
        self.doc[name] = data
        jsonfiles.write_atomic(self.path, json.dumps(self.doc, allow_nan=True))


def _flatten_state(opt_state):
    return [np.asarray(leaf).tolist() for leaf in jax.tree_util.tree_leaves(opt_state)]


def _unflatten_state(template, saved):
    leaves, treedef = jax.tree_util.tree_flatten(template)
    if len(leaves) != len(saved):
        raise TuningError("checkpoint optimiser state does not match this optimiser")
    new = [jnp.asarray(np.asarray(v, dtype=np.asarray(t).dtype)) for t, v in zip(leaves, saved)]
    return jax.tree_util.tree_unflatten(treedef, new)


# -- the gradient loop ---------------------------------------------------------------------

@dataclass
class OptimiseResult:
    best_theta: np.ndarray
    best_loss: float  # objective of the best point
    best_iteration: int
    initial_loss: float
    history: list
    skipped: int
    best_violation: float = 0.0
    al: dict | None = None


def adam_search(step: Callable, theta0, clip: Callable, iterations: int,
                learning_rate: float = 0.05, clip_norm: float = 1.0, *, n_constraints: int = 0,
                al_mu: float = 10.0, al_every: int = 5, checkpoint: Checkpointer | None = None,
                checkpoint_every: int = 5, section: str = "adam", iteration_offset: int = 0,
                phase: str = "adam", progress: bool = False, desc: str = "tune",
                callback: Callable | None = None, describe: Callable | None = None,
                extra: dict | None = None) -> OptimiseResult:
    """Adam on an augmented Lagrangian (the module docstring's loop).

    ``step(theta, lam, mu) -> (L, aux, grad)``: the Lagrangian value, ``aux`` with the
    objective ``f``, the constraint vector ``g`` (length ``n_constraints``), and the
    ``diverged``/``pinned`` shares; ``grad`` = dL/dtheta. ``clip`` projects into the bounds.
    With ``n_constraints=0`` this is plain Adam on ``f``. ``extra`` is stored in the
    checkpoint section as is (the caller's bookkeeping)."""
    describe = describe or (lambda th: {})
    tx = optax.chain(optax.clip_by_global_norm(clip_norm), optax.adam(learning_rate))

    theta = jnp.asarray(theta0, dtype=float)
    opt_state = tx.init(theta)
    prev_theta, scale, start = None, 1.0, 0
    best_theta, best_f, best_v, best_iter, initial_f = np.asarray(theta), math.inf, None, -1, None
    al = ALState([0.0] * n_constraints, float(al_mu))
    history: list[dict] = []
    skipped = 0
    sec = checkpoint.section(section) if checkpoint is not None and checkpoint.resuming else None
    if sec is not None:
        try:
            theta = jnp.asarray(sec["theta"], dtype=float)
            opt_state = _unflatten_state(opt_state, sec["opt_state"])
            prev_theta = None if sec["prev_theta"] is None else np.asarray(sec["prev_theta"])
            scale, start, skipped = float(sec["scale"]), int(sec["iteration"]), int(sec["skipped"])
            best_theta, best_f = np.asarray(sec["best_theta"]), float(sec["best_loss"])
            best_v = None if sec["best_violation"] is None else float(sec["best_violation"])
            best_iter, initial_f = int(sec["best_iteration"]), sec["initial_loss"]
            al = ALState.from_dict(sec["al"])
            history = list(sec["history"])
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as e:
            raise InputError(f"incomplete or malformed {section!r} section ({type(e).__name__}: "
                             f"{e}); delete it or start without --resume", checkpoint.path,
                             section) from None
        for name, ok in (("iteration", start >= 0), ("skipped", skipped >= 0),
                         ("scale", math.isfinite(scale) and 0.0 < scale <= 1.0),
                         ("history", all(isinstance(r, dict) for r in history))):
            if not ok:  # a negative iteration ran "forever", a NaN scale poisoned theta
                raise InputError(f"{name} is out of range or malformed; delete the section "
                                 "or start without --resume", checkpoint.path,
                                 f"{section}.{name}")
        for name, v in (("theta", theta), ("best_theta", best_theta), ("prev_theta", prev_theta)):
            if v is not None and (np.shape(v) != np.shape(theta0)
                                  or not np.all(np.isfinite(np.asarray(v, dtype=float)))):
                raise InputError(f"{name} must be {np.size(theta0)} finite numbers, got "
                                 f"{np.asarray(v).tolist()!r:.80}", checkpoint.path,
                                 f"{section}.{name}")

    def save(done):
        checkpoint.save(section, {
            "iteration": done, "theta": np.asarray(theta).tolist(),
            "prev_theta": None if prev_theta is None else np.asarray(prev_theta).tolist(),
            "scale": scale, "skipped": skipped, "opt_state": _flatten_state(opt_state),
            "best_theta": np.asarray(best_theta).tolist(), "best_loss": best_f,
            "best_violation": best_v, "best_iteration": best_iter, "initial_loss": initial_f,
            "al": al.to_dict(), "history": history, **(extra or {})})

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=iterations, initial=min(start, iterations), desc=desc, unit="it",
                   dynamic_ncols=True)
    try:
        for it in range(start, iterations):
            value, aux, grad = step(theta, np.asarray(al.lam), al.mu)
            value = float(value)
            grad_np = np.asarray(grad)
            f = float(aux["f"])
            g = np.asarray(aux.get("g", np.zeros(0)), dtype=float)
            finite = (np.isfinite(value) and bool(np.all(np.isfinite(grad_np)))
                      and bool(np.all(np.isfinite(g))))
            nan_fraction = float(np.mean(~np.isfinite(grad_np)))
            gnorm = float(np.linalg.norm(grad_np)) if finite else float("nan")
            v = violation(g) if finite else float("nan")
            if initial_f is None:
                if not finite:
                    raise TuningError("the initial gains give a non-finite loss or gradient; "
                                      "start from gains that keep the loop stable (--init)")
                initial_f = f
            at = np.asarray(theta)
            if finite:
                if better(f, v, best_f, best_v):
                    best_f, best_v, best_theta, best_iter = f, v, at, it + iteration_offset
                updates, opt_state = tx.update(jnp.asarray(grad_np), opt_state, theta)
                prev_theta = at
                theta = jnp.asarray(clip(at + scale * np.asarray(updates)))
                scale = min(1.0, 2.0 * scale)
                if n_constraints and (it + 1) % al_every == 0:
                    al = al_update(al, g)
            else:
                # Back off half-way; Adam never sees this gradient.
                skipped += 1
                scale *= 0.5
                back = prev_theta if prev_theta is not None else at
                theta = jnp.asarray(clip(back + 0.5 * (at - back)))
            row = {"iteration": it + iteration_offset, "phase": phase, "loss": value,
                   "objective": f, "violation": v, "best_loss": best_f,
                   "best_violation": float("nan") if best_v is None else best_v,
                   "grad_norm": gnorm, "nan_fraction": nan_fraction,
                   "diverged_fraction": float(np.mean(np.asarray(aux.get("diverged", 0.0)))),
                   "pinned_fraction": float(np.asarray(aux.get("pinned", float("nan")))),
                   "step_scale": scale, "skipped": skipped, "mu": al.mu, **describe(at)}
            history.append(row)
            done = it + 1
            if checkpoint is not None and (done % checkpoint_every == 0 or done == iterations):
                save(done)
            if bar is not None:
                bar.set_postfix(f=f"{f:.4g}", best=f"{best_f:.4g}", viol=f"{v:.2g}")
                bar.update(1)
            if callback is not None:
                callback(row)
    finally:
        if bar is not None:
            bar.close()

    if initial_f is None:
        raise TuningError("no iteration was run")
    return OptimiseResult(np.asarray(best_theta), float(best_f), int(best_iter),
                          float(initial_f), history, int(skipped),
                          0.0 if best_v is None else float(best_v), al.to_dict())


def optimise(value_and_grad, theta0, clip, iterations: int, learning_rate: float = 0.05,
             clip_norm: float = 1.0, *, ckpt_path=None, checkpoint_every: int = 5,
             resume: bool = False, fingerprint: str = "", settings: dict | None = None,
             health=None, describe=None, progress: bool = False, desc: str = "tune",
             callback=None) -> OptimiseResult:
    """Unconstrained Adam on any objective (the interface of earlier releases).

    ``value_and_grad(theta) -> ((value, diverged flags), grad)``; ``health(theta)`` the
    pinned share (or None). Checkpoints go to ``ckpt_path``."""

    def step(theta, lam, mu):
        (value, diverged), grad = value_and_grad(theta)
        pinned = float(health(theta)) if health is not None else float("nan")
        return value, {"f": value, "diverged": np.asarray(diverged), "pinned": pinned}, grad

    ck = (Checkpointer(ckpt_path, fingerprint, settings or {}, resume)
          if ckpt_path is not None else None)
    if resume and ck is None:
        raise ValueError("--resume: no checkpoint path")
    return adam_search(step, theta0, clip, iterations, learning_rate, clip_norm,
                       checkpoint=ck, checkpoint_every=checkpoint_every, progress=progress,
                       desc=desc, callback=callback, describe=describe)


# -- kept for the benchmarks and the loss tests: the plain penalty loss and its gradient ----

_STATIC = ("controller", "names", "weights", "objective", "config", "checkpoint", "Ts")


@partial(jax.jit, static_argnames=_STATIC)
def _value_and_grad(theta, base, batch, model, sensor_params, *, controller, names, weights,
                    objective, config, checkpoint, Ts):
    """(loss, diverged flags), d loss / d theta of the unconstrained batch loss."""

    def f(th):
        value, (_, m) = batch_loss(controller, gains_from_theta(th, base, names), model, batch,
                                   weights, objective, sensor_params, config, checkpoint, Ts)
        return value, m.diverged

    return jax.value_and_grad(f, has_aux=True)(theta)


# -- the tuner -----------------------------------------------------------------------------

def truth_config(params) -> PlantConfig:
    """The truth plant's configuration for a params argument: the file's ``model`` block
    (``hydroarc identify`` writes the valve order it selected) over :data:`TRUTH_CONFIG`;
    :data:`TRUTH_CONFIG` for in-memory params or the bundled plant."""
    return plant_files.plant_config_from_params(params, TRUTH_CONFIG)


def _validation_kwargs(validation: ValidationConfig, weights, objective, sensor_params, Ts,
                       config: PlantConfig = TRUTH_CONFIG):
    kw = dict(seeds=heldout_seeds(validation.seed_count), duration=validation.duration_s,
              weights=weights, objective=objective, sensor_params=sensor_params,
              config=config, Ts=Ts)
    if validation.payloads_kg is not None:
        kw["payloads_kg"] = validation.payloads_kg
    if validation.experiments is not None:
        kw["experiments"] = validation.experiments
    if validation.acceptance is not None:
        kw["acceptance"] = validation.acceptance
    return kw


def gains_controller(gains, default: str) -> str:
    """The controller a gains argument is for: a gains file's ``controller`` field (a file
    without one, or a pytree: ``default``)."""
    if isinstance(gains, (str, Path)):
        doc = jsonfiles.read_json(Path(gains), "gains file")
        name = doc.get("controller", default) if isinstance(doc, dict) else default
        return name if isinstance(name, str) else default
    return default


def reference_gains(validation: ValidationConfig, controller: str, initial):
    """(gains, description, controller) the gate judges against: ``validation.reference_gains``
    (for ``validation.reference_controller``, else the controller its file names, else
    ``controller``), or ``initial`` (the tuner's start) when that is None."""
    if validation.reference_gains is None:
        return initial, "the initial gains", controller
    name = validation.reference_controller or gains_controller(validation.reference_gains,
                                                               controller)
    g, source = gains_files.resolve_gains(validation.reference_gains, name)
    return g, source, name


def validate_gains(controller: str, gains, initial_gains, params: PlantParams,
                   validation: ValidationConfig = ValidationConfig(),
                   weights: LossWeights = LossWeights(), objective: str = "mean",
                   sensor_params: SensorParams = SensorParams(), Ts: float = 1e-3,
                   config: PlantConfig = TRUTH_CONFIG, reference_controller: str | None = None):
    """The held-out gate of ``validation`` on ``gains`` against ``initial_gains`` (gains of
    ``reference_controller``, default ``controller``), on the truth plant of ``config``."""
    kw = _validation_kwargs(validation, weights, parse_objective(objective), sensor_params, Ts,
                            config)
    return run_validation(controller, gains, initial_gains, params,
                          reference_controller=reference_controller, **kw)


def run_tuning(controller: str = "arc1", params: PlantParams | str | Path | None = None,
               init_gains=None, scenarios: ScenarioConfig = ScenarioConfig(),
               optimiser: OptimiserConfig = OptimiserConfig(),
               checkpoint: CheckpointConfig = CheckpointConfig(),
               validation: ValidationConfig = ValidationConfig(), *,
               sensor_params: SensorParams = SensorParams(), devices=None,
               progress: bool = True, callback: Callable[[dict], None] | None = None,
               candidates: Sequence = ()) -> TuneResult:
    """Tune the gains of ``controller`` ('arc1', 'arc2', 'pid') and check them held out.

    Args:
      params: a ``PlantParams``, a params.json path, a loaded params document (a dict,
        e.g. ``IdentificationResult.document()``), or None for the bundled default plant
        (the truth plant, with payload and perturbations applied per scenario, and the
        nominal model the controller is built on: theta3..6 the gains leave to the plant
        come from it). The structure (valve order, sub-steps) is the file's or the
        document's ``model`` block; bare ``PlantParams`` carry none and get
        :data:`TRUTH_CONFIG`.
      init_gains: a gains pytree, a gains.json path, or None for the bundled defaults.
      scenarios, optimiser, checkpoint, validation: see :mod:`tuning.config`.
      devices: the devices the batches are split over (default: the local devices; on CPU
        call ``hydroarc_jax.parallel.configure_cpu_devices`` first to get one per core).
      callback: called with each new history row (after the checkpoint of that step).
      candidates: other starting points (gains pytrees or gains.json paths, or (gains,
        description) pairs). Each gives its
        values of the *tuned* gains (the untuned ones stay ``init_gains``'); they and the
        start are evaluated on the training batch in one batch, and the search starts from
        the best of them (feasible first). ``init_gains`` stays the start the result
        reports against.

    Outputs are written by :func:`write_outputs`, not here (except the checkpoint).
    Raises ValueError for bad settings or a refused resume, TuningError when the initial
    gains give a non-finite loss or gradient.
    """
    import time

    t_start = time.perf_counter()
    config = truth_config(params)  # before resolving: the file's model block
    params, params_file, params_sha = plant_files.resolve_params(params)
    init_gains, init_source = gains_files.resolve_gains(init_gains, controller)
    opt = optimiser
    space = GainSpace.create(controller, init_gains, opt.tuned, opt.bounds_dict)
    Ts = scenarios.Ts
    try:
        import cma

        cma_version = cma.__version__
    except ImportError:  # pragma: no cover
        cma_version = None
    settings = {
        "controller": controller, "params_sha256": params_sha,
        "init_gains": gains_files.gains_document(controller, space.base)["gains"],
        "scenarios": scenarios.to_dict(), "optimiser": opt.to_dict(),
        "tuned": list(space.names),
        "bounds": {n: [lo, hi] for n, lo, hi in zip(space.names, space.lo, space.hi)},
        "sensor_params": sensor_params._asdict(),
        "truth_plant": describe_setup(params, config, sensor_params, Ts),
        "pycma": cma_version if opt.method in ("cma", "hybrid") else None,
        "iterations": int(opt.iterations), "polish_iterations": int(opt.polish_iterations),
        "checkpoint_every": int(checkpoint.every),
    }
    if validation.reference_gains is not None:  # (absent: fingerprints of earlier releases)
        settings["reference_gains"] = validation.to_dict()["reference_gains"]
    fingerprint = _fingerprint(settings)
    ck = None
    if checkpoint.out_dir is not None:
        ck = Checkpointer(Path(checkpoint.out_dir) / CHECKPOINT_FILE, fingerprint, settings,
                          checkpoint.resume)

    # the gate's reference gains (the start unless given); the search's relative limits
    # are taken from them too
    reference, reference_source, ref_controller = reference_gains(validation, controller,
                                                                  space.base)
    ref_for_limits = None if validation.reference_gains is None else reference
    problem = TuningProblem.create(controller, params, space, scenarios, opt.weights,
                                   opt.objective, opt.limits, sensor_params, config,
                                   devices, block=None if opt.method == "adam" else opt.popsize,
                                   reference=ref_for_limits,
                                   reference_controller=ref_controller)
    m = problem.cset.size

    def step(theta, lam, mu):
        (value, aux), grad = problem.value_and_grad(theta, lam, mu)
        return value, aux, grad

    def run_adam(theta0, iterations, lr, section, offset, phase, extra=None):
        return adam_search(step, theta0, space.clip, iterations, lr, opt.clip_norm,
                           n_constraints=m, al_mu=opt.al_mu, al_every=opt.al_every,
                           checkpoint=ck, checkpoint_every=checkpoint.every, section=section,
                           iteration_offset=offset, phase=phase, progress=progress,
                           desc=f"tune {controller} ({phase})", callback=callback,
                           describe=space.values, extra=extra)

    lo, hi = space.log_bounds()
    theta_start, start_fg, start_source = space.initial_theta(), None, "the initial gains"
    # a candidate is gains (pytree or path) or a (gains, description) pair
    cand = [(gains_files.resolve_gains(c[0], controller)[0], str(c[1]))
            if isinstance(c, tuple) and not hasattr(c, "_fields")
            else gains_files.resolve_gains(c, controller) for c in candidates]
    if cand:
        thetas = np.stack([space.clip(np.log([max(float(get_gain(g, n)), 1e-300)
                                              for n in space.names])) for g, _ in cand])
        ev = problem.evaluate(thetas)
        start_fg = (problem.initial_f, problem.initial_g)
        for i, (_, src) in enumerate(cand):
            f_i, g_i = float(ev["f"][i]), np.asarray(ev["g"][i])
            if better(f_i, violation(list(g_i)), start_fg[0], violation(list(start_fg[1]))):
                theta_start, start_fg, start_source = thetas[i], (f_i, g_i), src
    history: list = []
    if opt.method == "adam":
        res = run_adam(theta_start, opt.iterations, opt.learning_rate, "adam", 0,
                       "adam")
        best_theta, best_iter, history = res.best_theta, res.best_iteration, res.history
    else:
        cres = cma_search(problem.evaluate, theta_start, lo, hi,
                          generations=opt.iterations, popsize=opt.popsize, sigma0=opt.sigma0,
                          seed=opt.seed, checkpoint=ck, checkpoint_every=checkpoint.every,
                          stds=coordinate_stds(lo, hi) if opt.scaled_steps else None,
                          progress=progress, desc=f"tune {controller} (cma)",
                          callback=callback, describe=space.values,
                          start=start_fg or (problem.initial_f, problem.initial_g))
        for r in cres.history:
            r["phase"] = "cma"
        history = cres.history
        best_theta, best_iter = cres.best_theta[0], cres.best_generation[0]
        best_fg = (cres.best_f[0], cres.best_g[0])
        if opt.method == "hybrid" and opt.polish_iterations > 0:
            sec = ck.section("polish") if ck is not None else None
            if sec is not None and sec.get("from_generation") != opt.iterations:
                ck.drop("polish")  # CMA-ES was extended: polish its new best from scratch
            pres = run_adam(best_theta, opt.polish_iterations, opt.polish_learning_rate,
                            "polish", opt.iterations, "polish",
                            extra={"from_generation": opt.iterations})
            history = history + pres.history
            # keep the CMA point unless the polish found a better one (feasible first)
            f0, v0 = cres.best_f[0], cres.best_v[0]
            if better(pres.best_loss, pres.best_violation, f0, v0):
                best_theta, best_iter = pres.best_theta, pres.best_iteration
                best_fg = None  # judged by the gradient's evaluator: evaluate it once more

    # the returned point, evaluated once more with the evaluator the method compiled
    kept_start = False
    if opt.method == "adam":
        (_, aux), _ = problem.value_and_grad(best_theta, np.zeros(m), 1.0)
        final_f, g_vec = float(aux["f"]), np.asarray(aux["g"])
    elif best_fg is not None:
        # the search counted the start as its generation -1 point (feasible first), so the
        # progress bar's best, this result and the summary are the same point and numbers,
        # and a search never hands back gains worse than the ones it started from
        final_f, g_vec = float(best_fg[0]), np.asarray(best_fg[1])
        if best_iter < 0:  # the search's start: the initial gains or the chosen candidate
            best_theta = theta_start
            kept_start = start_source == "the initial gains"
    else:
        final = problem.evaluate(np.asarray(best_theta)[None, :])
        final_f, g_vec = float(final["f"][0]), final["g"][0]
    g_final = {n: float(v) for n, v in zip(problem.cset.names, g_vec)}

    # exactly the starting gains when the start was kept (exp(log(g)) may differ in the last bit)
    gains = space.base if kept_start else space.gains_numpy(best_theta)
    initial = space.base  # exactly the starting gains (exp(log(g)) may differ in the last bit)
    report = None
    if validation.enabled:
        val = validation if validation.experiments is not None else \
            dataclasses.replace(validation, experiments=tuple(scenarios.experiments))
        report = validate_gains(controller, gains, reference, params, val, opt.weights,
                                opt.objective, sensor_params, Ts, config,
                                reference_controller=ref_controller)
    wall = time.perf_counter() - t_start
    provenance = {
        "params_file": params_file, "params_sha256": params_sha,
        "scenarios": {**scenarios.to_dict(), "count": len(problem.labels),
                      "truth_plant": settings["truth_plant"]},
        "objective": opt.objective, "seeds": list(scenarios.seeds),
        "iterations": len(history), "method": opt.method,
        "initial_loss": problem.initial_f, "final_loss": final_f, "best_iteration": best_iter,
        "skipped_iterations": int(max([r.get("skipped", 0) for r in history] or [0])),
        "tuned": list(space.names), "initial_gains": init_source,
        "reference_gains": reference_source,
        "reference_controller": ref_controller,
        "optimiser": opt.to_dict(), "loss_weights": opt.weights._asdict(),
        "constraints": {"limits": opt.limits.to_dict(), "values": g_final,
                        "max_violation": violation(list(g_final.values())),
                        "hold_window_s": problem.hold_s},
        "devices": problem.n_devices, "wall_s": wall,
        "kept_start": kept_start,
        "search_start": start_source,
        "candidates": [src for _, src in cand],
        "version": hydroarc_jax.__version__,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "description": _METHOD_TEXT[opt.method],
    }
    return TuneResult(controller=controller, gains=gains, initial_gains=initial,
                      tuned=space.values(best_theta), initial=space.start_values(),
                      history=history, initial_loss=float(problem.initial_f),
                      final_loss=final_f, best_iteration=int(best_iter), validation=report,
                      provenance=provenance, settings=settings, method=opt.method,
                      constraints=g_final, wall_s=wall, reference_gains=reference,
                      reference_controller=ref_controller,
                      initial_constraints={n: float(v) for n, v in
                                           zip(problem.cset.names, problem.initial_g)},
                      reference_loss=float(problem.reference_f),
                      scenario_count=len(problem.labels), kept_start=kept_start,
                      search_start=start_source)


_METHOD_TEXT = {
    "adam": "Adam on log-gains, augmented Lagrangian for the limits, through the vmapped "
            "closed-loop rollout (hydroarc tune --method adam)",
    "cma": "pycma CMA-ES with ConstrainedFitnessAL, population evaluated as one vmapped "
           "device-sharded batch (hydroarc tune --method cma)",
    "hybrid": "pycma CMA-ES, then Adam polishing on the augmented Lagrangian "
              "(hydroarc tune --method hybrid)",
}


def tune(controller: str = "arc1", params: PlantParams | str | Path | None = None,
         init_gains=None, experiments: Sequence[str] | None = None,
         payloads_kg: Sequence[float] | None = None, seeds: int | Sequence[int] | None = None,
         perturbation: dict | None = "default", horizon_s: float | None = None,
         objective: str | None = None, iterations: int | None = None,
         learning_rate: float | None = None, clip_norm: float | None = None,
         tuned: Sequence[str] | None = None, bounds: dict | None = None,
         weights: LossWeights | None = None, heldout_payloads_kg=None,
         heldout_seed_count: int = 2, heldout_duration_s: float | None = None,
         sensor_params: SensorParams = SensorParams(), checkpoint: bool = True,
         out_dir: str | Path | None = None, checkpoint_every: int = 5, resume: bool = False,
         progress: bool = True, callback: Callable[[dict], None] | None = None,
         validate: bool = True, Ts: float = 1e-3, *, method: str | None = None,
         limits: Limits | None = None, acceptance=None, devices=None,
         scenarios: ScenarioConfig | None = None, optimiser: OptimiserConfig | None = None,
         reference_gains=None) -> TuneResult:
    """The keyword interface of earlier releases over :func:`run_tuning`.

    Every keyword left at None keeps the default of :class:`ScenarioConfig` /
    :class:`OptimiserConfig` (or of ``scenarios`` / ``optimiser`` when given);
    ``perturbation`` keeps its meaning ({} nominal only, None or "default" the default
    corners). ``checkpoint`` (the scan remat flag) is always on and ignored."""
    scen = scenarios or ScenarioConfig()
    sk = {}
    if experiments is not None:
        sk["experiments"] = tuple(experiments)
    if payloads_kg is not None:
        sk["payloads_kg"] = tuple(payloads_kg)
    if seeds is not None:
        sk["seeds"] = seeds
    if perturbation != "default":
        sk["perturbations"] = corners(perturbation if perturbation is not None
                                      else DEFAULT_PERTURBATION)
    if horizon_s is not None:
        sk["horizon_s"] = horizon_s
    sk["Ts"] = Ts
    scen = dataclasses.replace(scen, **sk)
    optc = optimiser or OptimiserConfig()
    ok = {}
    for k, v in (("method", method), ("objective", objective), ("iterations", iterations),
                 ("learning_rate", learning_rate), ("clip_norm", clip_norm),
                 ("weights", weights), ("limits", limits)):
        if v is not None:
            ok[k] = v
    if tuned is not None:
        ok["tuned"] = tuple(tuned)
    if bounds is not None:
        ok["bounds"] = bounds
    optc = dataclasses.replace(optc, **ok)
    ckc = CheckpointConfig(out_dir, checkpoint_every, resume)
    valc = ValidationConfig(enabled=validate,
                            payloads_kg=None if heldout_payloads_kg is None
                            else tuple(heldout_payloads_kg),
                            seed_count=heldout_seed_count, duration_s=heldout_duration_s,
                            acceptance=acceptance, reference_gains=reference_gains)
    return run_tuning(controller, params, init_gains, scen, optc, ckc, valc,
                      sensor_params=sensor_params, devices=devices, progress=progress,
                      callback=callback)


# -- outputs -------------------------------------------------------------------------------

def history_csv(history: list, names: Sequence[str] = ()) -> str:
    """One line per history row; the columns of every row in a stable order."""
    cols: list = []
    for row in history:
        for k in row:
            if k not in cols and k not in names:
                cols.append(k)
    # each column once: "iteration" is both the first column and one of HISTORY_COLUMNS
    order = [c for c in dict.fromkeys(("iteration", "search") + HISTORY_COLUMNS) if c in cols]
    cols = order + [c for c in cols if c not in order] + list(names)

    def fmt(v):
        if v is None:
            return ""
        if isinstance(v, str):
            return v
        if isinstance(v, (bool, np.bool_)):
            return str(int(v))
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        return repr(float(v))

    lines = [",".join(cols)]
    for row in history:
        lines.append(",".join(fmt(row.get(c)) for c in cols))
    return "\n".join(lines) + "\n"


def write_outputs(result: TuneResult, out_dir: str | Path, plot: bool = True) -> dict:
    """Write gains.json, history.csv, validation.json and tuning.png into ``out_dir`` (each
    atomically; gains.json last, so its presence means the run completed). Returns paths."""
    out = Path(out_dir)
    paths = {"gains": out / "gains.json", "history": out / "history.csv",
             "validation": out / "validation.json", "plot": out / "tuning.png"}
    val = result.validation.to_dict() if result.validation is not None else None
    if val is None:
        val = {"validated": False, "reasons": ["validation skipped"]}
    jsonfiles.write_atomic(paths["validation"], jsonfiles.dumps(val))
    jsonfiles.write_atomic(paths["history"], history_csv(result.history, list(result.tuned)))
    if plot:
        from .plots import tuning_figure_png

        jsonfiles.write_atomic(paths["plot"], tuning_figure_png(result))
    else:
        paths.pop("plot")
    gains_files.save_gains(paths["gains"], result.controller, result.gains,
                           provenance=result.provenance, validated=result.validated,
                           validation=val)
    return paths


__all__ = ["run_tuning", "tune", "validate_gains", "gains_controller", "write_outputs", "history_csv", "summary_lines",
           "TuneResult", "TuningError", "Checkpointer", "adam_search", "optimise",
           "CHECKPOINT_FILE", "ScenarioConfig", "OptimiserConfig", "CheckpointConfig",
           "ValidationConfig", "Limits"]
