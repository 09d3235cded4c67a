"""The settings of a tuning run as frozen objects (what :func:`tuning.tune.run_tuning` takes).

- :class:`ScenarioConfig`: the training batch (experiments, payloads, seeds, plant
  perturbations including the valve bandwidth, horizon).
- :class:`OptimiserConfig`: the method (``adam``, ``cma``, ``hybrid``), its budget and
  parameters, the tuned gains and bounds, the objective and the constraint limits.
- :class:`CheckpointConfig`: where checkpoints go, how often, and whether to resume.
- :class:`ValidationConfig`: the held-out gate (payloads, unseen seeds, duration, valve
  bandwidth corners, acceptance spec).

Each has ``to_dict()`` (JSON, for the fingerprint and the provenance). The classes are
frozen: derive a variant with ``dataclasses.replace(cfg, field=value)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

from hydroarc_jax import gains_files
from hydroarc_jax.experiments import get_experiment

from .limits import Limits
from .objective import LossWeights, parse_objective

# No JAX import here or in the modules above: the CLI reads these settings and their defaults
# (hydroarc tune --help, argument errors) without starting JAX.

METHODS = ("adam", "cma", "hybrid")
#: The file a tuning run checkpoints to inside its output folder.
CHECKPOINT_FILE = "checkpoint.json"
#: The held-out gate's payloads (kg): between and beyond the training ones.
HELDOUT_PAYLOADS_KG = (0.0, 7.5, 22.5, 37.5, 45.0)


class TuningError(RuntimeError):
    """The tuning cannot proceed (for example a non-finite gradient at the initial gains)."""

#: The default training experiments: each holds still after its move (fast-p2p 2.9 s,
#: slow-p2p 1.3 s inside 4 s) or exercises reversals (the sine's first period).
DEFAULT_TRAIN_EXPERIMENTS = ("fast-p2p", "sine", "slow-p2p")
DEFAULT_TRAIN_PAYLOADS_KG = (0.0, 15.0, 30.0, 45.0)
#: Default plant perturbations of the training batch: the nominal plant and the valve
#: bandwidth at -30 % and +30 % (what the acceptance gate checks: the valve is what the
#: design neglects). Each is a tuple of (plant field, multiplier) pairs.
DEFAULT_TRAIN_PERTURBATIONS = ((), (("valve_hz", 0.7),), (("valve_hz", 1.3),))


def _pert_list(value) -> tuple:
    out = []
    for p in value:
        items = p.items() if isinstance(p, Mapping) else p
        out.append(tuple(sorted((str(k), float(v)) for k, v in items)))
    return tuple(out)


def corners(relative: Mapping) -> tuple:
    """Nominal plus the all-low and all-high corners of ``{field: relative half-width}``
    (``kq`` for both flow gains; a negative half-width moves that field the opposite way, so
    ``{"beta_e": 0.2, "valve_hz": -0.3}`` pairs the stiffest oil with the slowest valve);
    ``{}``: the nominal plant only."""
    if not relative:
        return ((),)
    low = {k: 1.0 - float(v) for k, v in relative.items()}
    high = {k: 1.0 + float(v) for k, v in relative.items()}
    return _pert_list([{}, low, high])


@dataclass(frozen=True)
class ScenarioConfig:
    """The training batch: experiments x payloads x perturbations x seeds (see
    :mod:`tuning.loss`), each experiment cut to ``horizon_s``.

    ``seeds``: an int N (seeds 0..N-1) or a sequence. ``perturbations``: the plant
    variants, each {field: multiplier} (``{}`` the nominal plant; see :func:`corners` for
    the nominal/all-low/all-high set of a relative half-width). ``payloads_by_experiment``:
    {experiment: payloads} to give some experiments other payloads than ``payloads_kg``;
    ``horizons_by_experiment``: {experiment: seconds} to give some experiments another
    horizon than ``horizon_s`` (None: the experiment's full length). Experiments of one
    horizon form one vmapped group; the groups' metrics are joined before the loss and the
    constraints (a long sine beside short moves costs its own length, not everyone's)."""

    experiments: tuple = DEFAULT_TRAIN_EXPERIMENTS
    payloads_kg: tuple = DEFAULT_TRAIN_PAYLOADS_KG
    seeds: tuple = (0,)
    perturbations: tuple = DEFAULT_TRAIN_PERTURBATIONS
    horizon_s: float = 4.0
    payloads_by_experiment: tuple = ()
    Ts: float = 1e-3
    horizons_by_experiment: tuple = ()

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)
        set_("experiments", tuple(str(e) for e in self.experiments))
        set_("payloads_kg", tuple(float(p) for p in self.payloads_kg))
        seeds = self.seeds
        set_("seeds", tuple(range(int(seeds))) if isinstance(seeds, int)
             else tuple(int(s) for s in seeds))
        set_("perturbations", _pert_list(self.perturbations))
        if not self.perturbations:
            raise ValueError("at least one plant perturbation is needed ({} is the nominal)")
        pbe = self.payloads_by_experiment
        pbe = pbe.items() if isinstance(pbe, Mapping) else pbe
        set_("payloads_by_experiment",
             tuple((str(e), tuple(float(p) for p in ps)) for e, ps in pbe))
        hbe = self.horizons_by_experiment
        hbe = hbe.items() if isinstance(hbe, Mapping) else hbe
        set_("horizons_by_experiment",
             tuple((str(e), None if h is None else float(h)) for e, h in hbe))
        for e, h in self.horizons_by_experiment:
            if e not in self.experiments:
                raise ValueError(f"a horizon given for {e!r}, which is not a tuning experiment")
            if h is not None and not h > 0:
                raise ValueError(f"the horizon of {e!r} must be > 0, got {h}")
        if not self.experiments:
            raise ValueError("at least one experiment is needed")
        for e in self.experiments:
            get_experiment(e)  # ValueError naming the valid ones
        for e, _ in self.payloads_by_experiment:
            if e not in self.experiments:
                raise ValueError(f"payloads given for {e!r}, which is not a tuning experiment")
        if not self.seeds:
            raise ValueError("at least one noise seed is needed")
        if not self.payloads_kg:
            raise ValueError("at least one payload is needed")
        if not self.horizon_s > 0:
            raise ValueError("horizon must be > 0")

    @property
    def perturbation_dicts(self) -> list:
        return [dict(p) for p in self.perturbations]

    def payloads_for(self, experiment: str) -> tuple:
        return dict(self.payloads_by_experiment).get(experiment, self.payloads_kg)

    def horizon_for(self, experiment: str):
        """The horizon (s) ``experiment`` is cut to (None: its full length)."""
        return dict(self.horizons_by_experiment).get(experiment, self.horizon_s)

    def to_dict(self) -> dict:
        return {"experiments": list(self.experiments), "payloads_kg": list(self.payloads_kg),
                "seeds": list(self.seeds), "perturbations": self.perturbation_dicts,
                "horizon_s": float(self.horizon_s),
                "payloads_by_experiment": {e: list(p) for e, p in self.payloads_by_experiment},
                "Ts": self.Ts,
                # only when set: the fingerprints of earlier checkpoints stay valid
                **({"horizons_by_experiment": dict(self.horizons_by_experiment)}
                   if self.horizons_by_experiment else {})}


@dataclass(frozen=True)
class OptimiserConfig:
    """How to search. ``method``: ``adam`` (gradient, augmented Lagrangian), ``cma``
    (pycma CMA-ES with its ``ConstrainedFitnessAL``, the population evaluated as one
    vmapped, device-sharded batch) or ``hybrid`` (CMA-ES, then ``polish_iterations`` Adam
    steps from its best feasible point).

    ``iterations`` counts Adam steps (adam) or CMA-ES generations (cma, hybrid).
    ``limits``: the constraints (:class:`tuning.constraints.Limits`; ``Limits.none()`` for
    the plain penalty loss of earlier releases)."""

    method: str = "cma"
    iterations: int = 40
    # Adam (and the hybrid's polish)
    learning_rate: float = 0.05
    clip_norm: float = 1.0
    polish_iterations: int = 10
    polish_learning_rate: float = 0.02
    al_mu: float = 10.0
    al_every: int = 5
    # CMA-ES
    popsize: int = 12
    sigma0: float = 0.3
    seed: int = 1
    scaled_steps: bool = False  # per-coordinate initial steps by box width (coordinate_stds)
    # the problem
    objective: str = "mean"
    weights: LossWeights = LossWeights()
    limits: Limits = Limits()
    tuned: tuple | None = None
    bounds: tuple = ()  # ((name, (lo, hi)), ...)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; valid: {', '.join(METHODS)}")
        parse_objective(self.objective)
        b = self.bounds.items() if isinstance(self.bounds, Mapping) else self.bounds
        object.__setattr__(self, "bounds",
                           tuple((str(n), (float(lo), float(hi))) for n, (lo, hi) in b))
        if self.tuned is not None:
            object.__setattr__(self, "tuned", tuple(self.tuned))
        if self.iterations < 1:
            raise ValueError("iterations must be >= 1")
        if self.popsize < 2:
            raise ValueError("popsize must be >= 2")
        if not self.sigma0 > 0:
            raise ValueError("sigma0 must be > 0")
        if self.polish_iterations < 0:
            raise ValueError("polish_iterations must be >= 0")
        if not (self.learning_rate > 0 and self.clip_norm > 0 and self.al_mu > 0):
            raise ValueError("learning_rate, clip_norm and al_mu must be > 0")
        if self.al_every < 1:
            raise ValueError("al_every must be >= 1")

    @property
    def bounds_dict(self) -> dict:
        return {n: b for n, b in self.bounds}

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["weights"] = self.weights._asdict()
        d["limits"] = self.limits.to_dict()
        d["bounds"] = {n: list(b) for n, b in self.bounds}
        d["tuned"] = None if self.tuned is None else list(self.tuned)
        return d


@dataclass(frozen=True)
class CheckpointConfig:
    """Checkpoints: ``out_dir/checkpoint.json`` every ``every`` iterations (generations);
    ``resume`` continues it exactly. ``out_dir`` None: no checkpoint."""

    out_dir: Path | None = None
    every: int = 5
    resume: bool = False

    def __post_init__(self):
        if self.out_dir is not None:
            object.__setattr__(self, "out_dir", Path(self.out_dir))
        if self.every < 1:
            raise ValueError("checkpoint every must be >= 1")
        if self.resume and self.out_dir is None:
            raise ValueError("resume needs an out_dir holding the checkpoint")


@dataclass(frozen=True)
class ValidationConfig:
    """The held-out gate (:func:`tuning.validate.validate`). ``payloads_kg``/``experiments``
    None: the gate's defaults; ``seed_count`` unseen seeds from 1000; ``duration_s`` None:
    each experiment's full length; ``acceptance``: an AcceptanceSpec, a path to one, or None
    for the bundled default. ``enabled=False`` skips the gate.

    ``reference_gains``: the gains the gate's relative criteria (chatter, saturation, no error
    regression) and the required improvement are judged against — a gains pytree, a
    gains.json path, or None for the tuner's initial gains. Commissioning compares with the
    gains the machine runs today, which need not be where the search starts (the pipeline
    starts from the paper's gains with the adaptation's standstill schedule switched on and
    judges against the paper's gains as they are)."""

    enabled: bool = True
    payloads_kg: tuple | None = None
    experiments: tuple | None = None
    seed_count: int = 2
    duration_s: float | None = None
    acceptance: object = None
    reference_gains: object = None
    #: the controller ``reference_gains`` are for (None: the reference file's ``controller``
    #: field, else the tuned controller): the machine may run ARC1 while ARC1-V is tuned,
    #: and switching must not regress any cell against what it runs
    reference_controller: str | None = None

    def __post_init__(self):
        if self.payloads_kg is not None:
            object.__setattr__(self, "payloads_kg", tuple(float(p) for p in self.payloads_kg))
        if self.experiments is not None:
            object.__setattr__(self, "experiments", tuple(self.experiments))
        if self.seed_count < 1:
            raise ValueError("at least one held-out seed is needed")

    def to_dict(self) -> dict:
        acc = self.acceptance
        return {"enabled": self.enabled,
                "payloads_kg": None if self.payloads_kg is None else list(self.payloads_kg),
                "experiments": None if self.experiments is None else list(self.experiments),
                "seed_count": self.seed_count, "duration_s": self.duration_s,
                "acceptance": None if acc is None else (str(acc) if isinstance(acc, (str, Path))
                                                        else type(acc).__name__),
                "reference_gains": _describe_gains(self.reference_gains),
                # only when set: the fingerprints of earlier checkpoints stay valid
                **({"reference_controller": self.reference_controller}
                   if self.reference_controller is not None else {})}


def _describe_gains(g):
    """A JSON-able description of a gains argument (None, a path, or a pytree's values)."""
    if g is None:
        return None
    if isinstance(g, (str, Path)):
        return str(g)
    return gains_files.gains_values(g)


__all__ = ["METHODS", "CHECKPOINT_FILE", "HELDOUT_PAYLOADS_KG", "TuningError", "ScenarioConfig", "OptimiserConfig", "CheckpointConfig",
           "ValidationConfig", "DEFAULT_TRAIN_EXPERIMENTS", "DEFAULT_TRAIN_PAYLOADS_KG",
           "DEFAULT_TRAIN_PERTURBATIONS", "corners"]
