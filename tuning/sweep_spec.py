"""The sweep's inputs: grid and fixed-value specs, payloads, experiments and the ranking
metric, parsed and checked (every error an :class:`~hydroarc_jax.errors.InputError` naming the
flag), and the sweep's defaults.

No JAX import: ``hydroarc sweep`` checks its whole command line before JAX starts. The
evaluation is :mod:`tuning.sweep`, which re-exports these names.
"""

from __future__ import annotations

import numpy as np

from hydroarc_jax import input_limits
from hydroarc_jax.controllers.registry import CONTROLLER_NAMES, gain_names, gain_specs
from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import EXPERIMENT_NAMES, is_experiment
from hydroarc_jax.params import PAYLOAD_RANGE_KG

DEFAULT_PAYLOADS_KG = (0.0, 15.0, 30.0, 45.0)
DEFAULT_EXPERIMENTS = ("fast-p2p",)
DEFAULT_RANK_BY = "mean_max_error_m"


def sweep_names(controller: str) -> tuple:
    """The scalar gain names a grid or a fixed value may use for ``controller``."""
    if controller not in CONTROLLER_NAMES:
        raise InputError(f"unknown controller {controller!r}; valid: "
                         f"{', '.join(CONTROLLER_NAMES)}", field="controller")
    return gain_names(controller)


def linspace_axis(start: float, stop: float, count: int) -> np.ndarray:
    """``count`` evenly spaced values from ``start`` to ``stop`` inclusive."""
    return np.linspace(float(start), float(stop), int(count))


def _check_name(controller: str, name: str, what: str):
    valid = sweep_names(controller)
    if name not in valid:
        raise InputError(f"unknown gain {name!r} for {controller}; valid names: "
                         f"{', '.join(valid)}", field=what)


def _check_value(controller: str, name: str, v: float, what: str):
    if not np.isfinite(v):
        raise InputError(f"{name} = {v!r} is not finite", field=what)
    if gain_specs(controller)[name].zero_ok:
        if v < 0:
            raise InputError(f"{name} must be >= 0, got {v!r}", field=what)
    elif not v > 0:
        raise InputError(f"{name} must be > 0 (gains are positive), got {v!r}", field=what)


def _split_spec(text: str, controller: str, what: str, expected: str) -> tuple[str, str]:
    """``NAME=REST`` -> (a valid gain name of ``controller``, REST); InputError naming
    ``what`` and the ``expected`` form otherwise."""
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep:
        raise InputError(f"expected {expected}", field=what)
    _check_name(controller, name, what)
    return name, rest


def parse_grid_spec(text: str, controller: str) -> tuple[str, np.ndarray]:
    """Parse ``name=start:stop:count`` (``count`` values, linspace, both ends included)."""
    what = f"--grid {text}"
    name, rng = _split_spec(text, controller, what, "name=start:stop:count, e.g. kp=5:40:8")
    parts = rng.split(":")
    if len(parts) != 3:
        raise InputError("expected name=start:stop:count, e.g. kp=5:40:8", field=what)
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise InputError(f"start and stop must be numbers, got {parts[0]!r}, {parts[1]!r}",
                         field=what) from None
    try:
        count = int(parts[2])
    except ValueError:
        raise InputError(f"count must be an integer, got {parts[2]!r}", field=what) from None
    return name, validated_axis(controller, name, start, stop, count, what)


def validated_axis(controller: str, name: str, start: float, stop: float, count: int,
                   what: str = "grid"):
    """Check a range and return its linspace. A range must go up (start < stop) and hold
    at least 2 values; a single value belongs in ``fixed``."""
    for v in (start, stop):
        _check_value(controller, name, v, what)
    if count < 2:
        raise InputError(f"empty range: count must be >= 2, got {count} "
                         f"(use --fixed {name}=VALUE for one value)", field=what)
    if not start < stop:
        kind = "empty" if start == stop else "reversed"
        raise InputError(f"{kind} range: start {start!r} must be < stop {stop!r}",
                         field=what)
    return linspace_axis(start, stop, count)


def parse_fixed_spec(text: str, controller: str) -> tuple[str, float]:
    """Parse ``name=value``."""
    what = f"--fixed {text}"
    name, val = _split_spec(text, controller, what, "name=value, e.g. k3s=19")
    try:
        v = float(val)
    except ValueError:
        raise InputError(f"value must be a number, got {val!r}", field=what) from None
    _check_value(controller, name, v, what)
    return name, v


def check_grid(controller: str, grid: dict, fixed: dict) -> None:
    """Validate names and values of a grid and its fixed values (raises InputError)."""
    if not grid:
        raise InputError("the grid is empty: give at least one --grid name=start:stop:count",
                         field="grid")
    for name, axis in grid.items():
        _check_name(controller, name, f"grid {name}")
        axis = np.asarray(axis, dtype=float)
        if axis.ndim != 1 or axis.size < 1:
            raise InputError("a grid axis must be a non-empty 1-D array", field=f"grid {name}")
        for v in axis:
            _check_value(controller, name, float(v), f"grid {name}")
    for name, v in fixed.items():
        _check_name(controller, name, f"fixed {name}")
        _check_value(controller, name, float(v), f"fixed {name}")
    both = sorted(set(grid) & set(fixed))
    if both:
        raise InputError(f"{both} given both as a grid axis and as a fixed value",
                         field="fixed")


def parse_payloads(text: str, allow_outside: bool = False) -> tuple[list[float], list[str]]:
    """Parse ``0,15,30,45`` (kg). Returns (payloads, warnings); the checks are
    :func:`hydroarc_jax.input_limits.check_payloads`."""
    try:
        vals = [float(t) for t in input_limits.list_items(text, "--payloads-kg")]
    except ValueError:
        raise InputError(f"expected comma-separated numbers in kg, got {text!r}",
                         field="--payloads-kg") from None
    lo, hi = PAYLOAD_RANGE_KG
    return check_payloads(vals, allow_outside), [
        f"payload {v:g} kg is outside the arm's {lo:g}..{hi:g} kg"
        for v in input_limits.payloads_outside_rating(vals)]


def check_payloads(vals, allow_outside: bool = False) -> list[float]:
    return input_limits.check_payloads(vals, allow_outside)


def check_experiments(names) -> list[str]:
    names = list(names)
    if not names:
        raise InputError("no experiments given", field="--experiments")
    for n in names:
        if not is_experiment(n):
            raise InputError(f"unknown experiment {n!r}; valid: {', '.join(EXPERIMENT_NAMES)}, "
                             "FILE.json:NAME or FILE.csv", field="--experiments")
    return names


#: Aggregated metric names (SI units in the suffix), in CSV column order.
METRIC_NAMES = (
    "mean_max_error_m", "max_max_error_m", "mean_rms_error_m", "max_rms_error_m",
    "mean_final_error_m", "mean_max_error_ref_m", "mean_rms_error_ref_m",
    "max_abs_u_V", "mean_saturation_fraction", "max_saturation_fraction",
    "p_min_Pa", "p_max_Pa", "diverged_fraction", "mean_du_rms_V",
)


def metric_names(experiments) -> list:
    """The names :func:`aggregate` produces for these experiments (valid ``rank_by``)."""
    names = list(METRIC_NAMES)
    if len(experiments) > 1:
        for e in experiments:
            names += [f"{e}:mean_max_error_m", f"{e}:mean_rms_error_m"]
    return names


def check_rank_by(rank_by: str, experiments) -> str:
    valid = metric_names(experiments)
    if rank_by not in valid:
        raise InputError(f"unknown metric {rank_by!r}; valid: {', '.join(valid)}",
                         field="--rank-by")
    return rank_by
