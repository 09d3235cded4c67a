"""Batch gain sweeps: the closed loop on the truth plant over a cartesian grid of gains.

A sweep evaluates every point of a grid of scalar gains (any gain name of the controller
registry, :mod:`hydroarc_jax.controllers.registry`: for the ARC ``kp``, ``k2s``, ``k3s``,
``gamma1`` .. ``gamma6``, ``w2``, ``w3``, ``wf``) over a batch of scenarios (payloads x
experiments x noise seeds, built by :mod:`hydroarc_jax.scenarios`) and aggregates the
metrics per point. Library use::

    from tuning.sweep import sweep_grid, linspace_axis
    res = sweep_grid("arc1", {"kp": linspace_axis(5, 40, 8), "k2s": linspace_axis(5, 40, 8)},
                     fixed={"k3s": 19.0}, payloads_kg=[0, 15, 30, 45],
                     experiments=["fast-p2p"])
    res.metrics["mean_max_error_m"], res.best_index, res.best_gains()

Structure (so that a multi-process run can split the work):

* :func:`grid_points` flattens the grid into ``points`` (name -> (G,) arrays, C order: the
  last grid axis varies fastest);
* :func:`evaluate_points` runs any list of points in chunks of ``chunk_size`` points, each
  chunk vmapped and sharded over ``devices`` (:func:`hydroarc_jax.parallel.shard_vmap`),
  and returns the raw per-scenario metrics ``{experiment: Metrics of (G, P, S) arrays}``.
  Points are independent, so a process can evaluate a slice of them (:func:`split_points`)
  and the slices can be concatenated (:func:`concat_raw`) in point order; :func:`sweep_grid`
  takes the evaluator as an argument, so a multi-process run
  (:func:`tuning.distributed.evaluate_points_distributed`) plugs in without the sweep
  knowing about it;
* :func:`summarize` aggregates the raw metrics over scenarios and picks the best point.

The plant is the full truth plant by default: the plant file's first-order valve, friction,
saturation and sensor noise (common random numbers: seed s gives the same noise to every grid point).
Memory: the rollout runs with ``record=False``, so a chunk holds only its carries and
metrics; ``chunk_size`` bounds how many rollouts are in flight at once.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from hydroarc_jax import gains_files, plant_files
from hydroarc_jax.controllers.registry import get_gain, set_gains
from hydroarc_jax.errors import InputError
from hydroarc_jax.parallel import batch_mesh, shard_vmap
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.rollout import Metrics
from hydroarc_jax.scenarios import make_batch, scenario_metrics

from .sweep_spec import (  # noqa: F401  (re-exported: the grid specs and their checks)
    DEFAULT_EXPERIMENTS, DEFAULT_PAYLOADS_KG, DEFAULT_RANK_BY, METRIC_NAMES, _check_name,
    _check_value, check_experiments, check_grid, check_payloads, check_rank_by, linspace_axis,
    metric_names, parse_fixed_spec, parse_grid_spec, parse_payloads, sweep_names,
    validated_axis,
)


def gain_value(gains, name: str) -> float:
    """The current value of a sweepable name in ``gains``."""
    return get_gain(gains, name)


def apply_values(gains, values: dict):
    """``gains`` with the named scalars replaced (traceable: values may be tracers)."""
    return set_gains(gains.as_arrays(), values)


# -- evaluation --------------------------------------------------------------------------

def grid_points(grid: dict) -> dict:
    """The cartesian product of the grid axes as name -> (G,) arrays (C order: the last
    axis varies fastest, so ``values.reshape(shape)`` recovers the grid)."""
    names = list(grid)
    axes = [np.asarray(grid[n], dtype=float) for n in names]
    mesh = np.meshgrid(*axes, indexing="ij")
    return {n: m.reshape(-1) for n, m in zip(names, mesh)}


def n_points(points: dict) -> int:
    return int(np.asarray(next(iter(points.values()))).shape[0])


def split_points(points: dict, n_parts: int, part: int) -> tuple[dict, slice]:
    """The ``part``-th of ``n_parts`` contiguous slices of ``points`` (sizes differ by at
    most one) and the slice itself, for giving each process its share."""
    G = n_points(points)
    bounds = np.linspace(0, G, n_parts + 1).round().astype(int)
    sl = slice(int(bounds[part]), int(bounds[part + 1]))
    return {k: np.asarray(v)[sl] for k, v in points.items()}, sl


def concat_raw(parts: Sequence[dict]) -> dict:
    """Concatenate raw metrics of consecutive point slices (the inverse of splitting)."""
    exps = list(parts[0])
    return {e: Metrics(*(np.concatenate([np.asarray(getattr(p[e], f)) for p in parts], axis=0)
                         for f in Metrics._fields)) for e in exps}


def _point_evaluator(controller: str, base_gains, params: PlantParams, names: tuple,
                     sensor_params: SensorParams, config: PlantConfig, Ts: float, mesh):
    """A sharded function: (values (C, len(names)), ScenarioBatch of N rows) -> Metrics of
    (C, N). Every point meets the same scenarios (replicated on every device)."""
    base = base_gains.as_arrays()

    def one_point(values, batch):
        gains = set_gains(base, dict(zip(names, values)))
        return scenario_metrics(controller, gains, params, batch, sensor_params, config,
                                checkpoint=False, Ts=Ts)

    return shard_vmap(one_point, mesh, shared=True)


def evaluate_points(controller: str, points: dict, base_gains, params: PlantParams,
                    payloads_kg: Sequence[float], experiments: Sequence[str],
                    seeds: Sequence[int] = (0,), chunk_size: int = 64, devices=None,
                    sensor_params: SensorParams = SensorParams(),
                    config: PlantConfig = PlantConfig(), Ts: float = 1e-3,
                    duration: float | None = None, progress=None) -> dict:
    """Run every point of ``points`` (name -> (G,) values; the other gains from
    ``base_gains``) over payloads x seeds for each experiment.

    Returns ``{experiment: Metrics}`` with numpy fields of shape (G, P, S). Chunks of
    ``chunk_size`` points per device (``chunk_size x n_devices`` points per call) are
    vmapped and sharded over ``devices`` (default: this process's local devices); every
    chunk is padded to the same size, so each experiment compiles once. ``duration``
    (s) shortens every experiment (quick checks); None runs each one whole.
    ``progress(n)`` is called after each chunk with the number of points done.
    """
    names = tuple(points)
    values = np.stack([np.asarray(points[n], dtype=float) for n in names], axis=1)
    G = values.shape[0]
    mesh = batch_mesh(devices)
    n_dev = mesh.devices.size
    # chunk_size counts points per device: every device then runs the same program on the
    # same block width whatever the device count, which makes a sharded sweep equal to a
    # one-device sweep to the last bit (XLA may vectorise a different block width
    # differently, which moves some metrics by an ulp). No block wider than the grid needs.
    per_device = max(1, min(int(chunk_size), -(-G // n_dev)))
    chunk = per_device * n_dev
    run = _point_evaluator(controller, base_gains, params, names, sensor_params, config, Ts,
                           mesh)
    P, S = len(payloads_kg), len(seeds)
    out = {}
    for exp_name in experiments:
        batch, _ = make_batch(params, [exp_name], payloads_kg, seeds, horizon_s=duration, Ts=Ts)
        parts = []
        for start in range(0, G, chunk):
            rows = values[start:start + chunk]
            n = rows.shape[0]
            if n < chunk:  # pad the last chunk to the compiled size
                rows = np.concatenate([rows, np.repeat(rows[-1:], chunk - n, axis=0)])
            m = jax.device_get(run(jnp.asarray(rows), batch))
            parts.append(Metrics(*(np.asarray(a)[:n].reshape((n, P, S)) for a in m)))
            if progress is not None:
                progress(n)
        out[exp_name] = Metrics(*(np.concatenate([getattr(p, f) for p in parts], axis=0)
                                  for f in Metrics._fields))
    return out


# -- aggregation -------------------------------------------------------------------------

def aggregate(raw: dict) -> dict:
    """Per-point metrics over all scenarios (experiments x payloads x seeds): name -> (G,).

    With more than one experiment, ``<experiment>:mean_max_error_m`` and
    ``<experiment>:mean_rms_error_m`` are added. A diverged rollout is frozen at its
    divergence step, so its errors are finite but describe only the part before it: look at
    ``diverged_fraction`` first (the best point is chosen among points that never diverge).
    """
    def cat(f):  # (G, n_scenarios) over every experiment
        return np.concatenate([np.asarray(getattr(m, f), dtype=float).reshape(
            np.shape(getattr(m, f))[0], -1) for m in raw.values()], axis=1)

    agg = {
        "mean_max_error_m": cat("max_error").mean(1),
        "max_max_error_m": cat("max_error").max(1),
        "mean_rms_error_m": cat("rms_error").mean(1),
        "max_rms_error_m": cat("rms_error").max(1),
        "mean_final_error_m": cat("final_error").mean(1),
        "mean_max_error_ref_m": cat("max_error_ref").mean(1),
        "mean_rms_error_ref_m": cat("rms_error_ref").mean(1),
        "max_abs_u_V": cat("max_abs_u").max(1),
        "mean_saturation_fraction": cat("saturation_fraction").mean(1),
        "max_saturation_fraction": cat("saturation_fraction").max(1),
        "p_min_Pa": np.minimum(cat("p1_min").min(1), cat("p2_min").min(1)),
        "p_max_Pa": np.maximum(cat("p1_max").max(1), cat("p2_max").max(1)),
        "diverged_fraction": cat("diverged").mean(1),
    }
    agg["mean_du_rms_V"] = cat("du_rms").mean(1)  # command chatter: RMS of u_V[k]-u_V[k-1]
    if len(raw) > 1:
        for e, m in raw.items():
            G = np.shape(m.max_error)[0]
            agg[f"{e}:mean_max_error_m"] = np.asarray(m.max_error).reshape(G, -1).mean(1)
            agg[f"{e}:mean_rms_error_m"] = np.asarray(m.rms_error).reshape(G, -1).mean(1)
    return agg


def best_index(metrics: dict, rank_by: str = DEFAULT_RANK_BY) -> int:
    """Index of the point with the lowest ``rank_by`` among points with no diverged
    scenario (among all points if every one diverged somewhere)."""
    score = np.asarray(metrics[rank_by], dtype=float)
    ok = np.asarray(metrics["diverged_fraction"]) == 0
    if ok.any():
        score = np.where(ok, score, np.inf)
    return int(np.argmin(score))


@dataclass
class SweepResult:
    """A finished sweep. ``points`` and ``metrics`` are name -> (G,) arrays in grid C order
    (``metrics[k].reshape(shape)`` gives the grid); ``raw`` holds per-scenario Metrics of
    shape (G, P, S) per experiment; ``reference`` the same aggregates for the paper's point
    (the bundled default gains of the controller)."""

    controller: str
    grid: dict
    fixed: dict
    base_gains: object
    points: dict
    metrics: dict
    raw: dict
    payloads_kg: list
    experiments: list
    seeds: list
    rank_by: str
    best_index: int
    reference_values: dict
    reference_metrics: dict
    timing: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple:
        return tuple(len(a) for a in self.grid.values())

    def point(self, i: int) -> dict:
        return {k: float(v[i]) for k, v in self.points.items()}

    def best_point(self) -> dict:
        return self.point(self.best_index)

    def best_gains(self):
        """The full gains of the best point (base gains, fixed values, best grid values)."""
        return apply_values(self.base_gains, self.best_point())

    def row(self, i: int) -> dict:
        rec = self.point(i)
        rec.update({k: float(v) for k, v in self.fixed.items()})
        rec.update({k: float(v[i]) for k, v in self.metrics.items()})
        return rec


def summarize(controller: str, grid: dict, fixed: dict, base_gains, points: dict, raw: dict,
              payloads_kg, experiments, seeds, rank_by: str, reference_values: dict,
              reference_raw: dict, timing: dict | None = None,
              settings: dict | None = None) -> SweepResult:
    """Aggregate raw metrics (possibly gathered from several processes) into a result."""
    metrics = aggregate(raw)
    if rank_by not in metrics:
        raise InputError(f"unknown metric {rank_by!r}; valid: {', '.join(metrics)}",
                         field="--rank-by")
    ref = {k: float(v[0]) for k, v in aggregate(reference_raw).items()}
    return SweepResult(
        controller=controller, grid={k: np.asarray(v, dtype=float) for k, v in grid.items()},
        fixed=dict(fixed), base_gains=base_gains, points=points, metrics=metrics, raw=raw,
        payloads_kg=list(payloads_kg), experiments=list(experiments), seeds=list(seeds),
        rank_by=rank_by, best_index=best_index(metrics, rank_by),
        reference_values=reference_values, reference_metrics=ref,
        timing=dict(timing or {}), settings=dict(settings or {}),
    )


def _same_vectors(a, b) -> bool:
    """Whether two gain sets agree in every field that is not a sweepable scalar."""
    for f in a._fields:
        va, vb = np.asarray(getattr(a, f), dtype=float), np.asarray(getattr(b, f), dtype=float)
        if va.ndim and f != "gamma" and not np.array_equal(va, vb):
            return False
    return True


@dataclass(frozen=True)
class SweepConfig:
    """What every grid point is evaluated on, and how (the sweep's settings object).

    payloads_kg, experiments, seeds: the scenario batch (payloads x seeds per experiment);
    duration: run only the first ``duration`` seconds of each experiment (quick checks);
    chunk_size: grid points per device per vmapped call (bounds each device's memory:
    chunk_size x payloads x seeds rollouts in flight per device); devices: the devices to
    shard each chunk over (default ``jax.local_devices()``); rank_by: the aggregated metric
    that picks the best point; allow_payload_outside: accept payloads beyond the rating.
    """

    payloads_kg: tuple = DEFAULT_PAYLOADS_KG
    experiments: tuple = DEFAULT_EXPERIMENTS
    seeds: tuple = (0,)
    duration: float | None = None
    chunk_size: int = 64
    devices: tuple | None = None
    sensor_params: SensorParams = SensorParams()
    config: PlantConfig = PlantConfig()
    Ts: float = 1e-3
    rank_by: str = DEFAULT_RANK_BY
    allow_payload_outside: bool = False


def sweep_grid(controller: str, grid: dict, fixed: dict | None = None,
               params: PlantParams | None = None, base_gains=None,
               settings: SweepConfig | None = None, *, progress: bool = False,
               evaluate=None, **overrides) -> SweepResult:
    """Evaluate the cartesian ``grid`` (name -> 1-D values) of gains.

    Args:
      controller: a controller of the registry ('arc1', 'arc2', 'pid').
      grid: sweepable name (:func:`sweep_names`) -> increasing values.
      fixed: names held at one value (override ``base_gains``).
      params: the plant (default: the bundled one); it is both the truth plant (with each
        payload) and the controller's nominal model, as in ``hydroarc simulate``.
      base_gains: the gains the grid and fixed values are put into (default: the bundled
        gains of the controller, i.e. the paper's for the ARC).
      settings: a :class:`SweepConfig` (default ``SweepConfig()``); ``overrides`` are its
        fields by name (``payloads_kg=[0, 45]``), applied on top.
      progress: show a tqdm bar.
      evaluate: the grid evaluator, with the signature of :func:`evaluate_points` (the
        default); :func:`tuning.distributed.evaluate_points_distributed` splits the points
        across the processes of a ``jax.distributed`` run and gathers them.

    Also evaluates the paper's point (the bundled default gains, unchanged) on the same
    scenarios, as ``reference_metrics``.
    """
    unknown = sorted(set(overrides) - set(SweepConfig.__dataclass_fields__))
    if unknown:
        raise TypeError(f"sweep_grid() got unknown settings {unknown}")
    cfg = dataclasses.replace(settings or SweepConfig(), **overrides)
    payloads_kg, experiments, seeds = cfg.payloads_kg, cfg.experiments, cfg.seeds
    chunk_size, devices, sensor_params = cfg.chunk_size, cfg.devices, cfg.sensor_params
    config, Ts, rank_by, duration = cfg.config, cfg.Ts, cfg.rank_by, cfg.duration
    allow_payload_outside = cfg.allow_payload_outside
    fixed = dict(fixed or {})
    params = params if params is not None else plant_files.load_params()
    default_gains = gains_files.load_gains(None, controller)[1]
    base = base_gains if base_gains is not None else default_gains
    check_grid(controller, grid, fixed)
    payloads_kg = check_payloads(payloads_kg, allow_payload_outside)
    experiments = check_experiments(experiments)
    check_rank_by(rank_by, experiments)
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise InputError("need at least one noise seed", field="--seeds")
    base = apply_values(base, fixed)
    points = grid_points(grid)
    G = n_points(points)
    names = sweep_names(controller)
    reference_values = {n: gain_value(default_gains, n) for n in names}
    # Every sweepable name becomes a column (grid values, or the base value), so the
    # paper's point can ride along as one extra row of the same compiled batch when the
    # base gains differ from the defaults only in sweepable scalars (no second compile).
    full = {n: points[n] if n in points else np.full(G, gain_value(base, n)) for n in names}
    ref_in_batch = _same_vectors(base, default_gains)
    if ref_in_batch:
        full = {n: np.append(full[n], reference_values[n]) for n in names}
    kw = dict(params=params, payloads_kg=payloads_kg, experiments=experiments, seeds=seeds,
              chunk_size=chunk_size, devices=devices, sensor_params=sensor_params,
              config=config, Ts=Ts, duration=duration)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_points(full) * len(experiments), unit="pt", desc="sweep",
                   dynamic_ncols=True)
    t0 = time.perf_counter()
    try:
        raw_all = (evaluate or evaluate_points)(controller, full, base_gains=base,
                           progress=bar.update if bar is not None else None, **kw)
        if not ref_in_batch:
            ref_raw = evaluate_points(controller, {n: np.array([v]) for n, v in
                                                   reference_values.items()},
                                      base_gains=default_gains, **{**kw, "chunk_size": 1})
    finally:
        if bar is not None:
            bar.close()
    t_grid = time.perf_counter() - t0
    raw = {e: Metrics(*(a[:G] for a in m)) for e, m in raw_all.items()}
    if ref_in_batch:
        ref_raw = {e: Metrics(*(a[G:] for a in m)) for e, m in raw_all.items()}

    n_rollouts = n_points(full) * len(payloads_kg) * len(seeds) * len(experiments)
    timing = {
        "wall_s": t_grid, "n_points": G, "reference_in_batch": ref_in_batch,
        "n_rollouts": n_rollouts, "rollouts_per_s": n_rollouts / t_grid if t_grid > 0 else None,
        "n_devices": batch_mesh(devices).devices.size,
        "devices": [str(d) for d in batch_mesh(devices).devices.flat],
        "chunk_size": int(chunk_size),
        "n_processes": jax.process_count(),
    }
    settings = {
        "Ts_s": Ts, "duration_s": duration, "sensor_params": dict(sensor_params._asdict()),
        "valve_order": config.valve_order, "n_substeps": config.n_substeps,
    }
    return summarize(controller, grid, fixed, base, points, raw, payloads_kg, experiments,
                     seeds, rank_by, reference_values, ref_raw, timing, settings)
