"""Tuning of controller gains over a batch of closed-loop scenarios.

The objective (:mod:`tuning.loss`, its settings in :mod:`tuning.objective`) and the
constraints (:mod:`tuning.constraints`, their numbers in :mod:`tuning.limits`) over the
core's scenario batch (:mod:`tuning.problem`), the frozen settings (:mod:`tuning.config`),
the methods with checkpoints and exact resume (:mod:`tuning.tune`: Adam on an augmented
Lagrangian; :mod:`tuning.cma_search`: pycma CMA-ES; hybrid), the Pareto front
(:mod:`tuning.pareto`), the acceptance gate (:mod:`tuning.acceptance`,
:mod:`tuning.validate`), batch gain sweeps (:mod:`tuning.sweep`, its grid specs in
:mod:`tuning.sweep_spec`, multi-process in :mod:`tuning.distributed`). It stands on the core
(:mod:`hydroarc_jax`) only: it reads a ``PlantParams`` and writes gains.

The settings modules (config, limits, objective, sweep_spec) import no JAX, so the CLI parses
and checks its flags without starting it; the public names below are imported on first use.
"""

from hydroarc_jax.lazy import lazy_exports

#: Public name -> the submodule that defines it.
_PUBLIC = {"CheckpointConfig": "config", "OptimiserConfig": "config",
           "ScenarioConfig": "config", "ValidationConfig": "config", "Limits": "limits",
           "SweepResult": "sweep", "evaluate_points": "sweep", "grid_points": "sweep",
           "sweep_grid": "sweep", "TuneResult": "tune", "run_tuning": "tune",
           "write_outputs": "tune", "ValidationReport": "validate"}
# The functions tuning.tune.tune and tuning.validate.validate share their modules' names, so
# the package does not offer them by the short name (after `import tuning.tune` the attribute
# is the module); import them from their modules.

__all__ = list(_PUBLIC)
__getattr__, __dir__ = lazy_exports(__name__, _PUBLIC)
