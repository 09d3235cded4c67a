"""High-level simulation API: one experiment, or a vmapped batch of scenarios.

These are the functions the CLI's ``simulate`` and ``compare`` call; a notebook user calls
them directly::

    from hydroarc_jax.simulate import simulate
    res = simulate("arc1", "fast-p2p", payload_kg=0.0, seed=1)
    res.summary["max_error_m"], res.series["x"]
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from . import gains_files, plant, plant_files, sensors
from .controllers import make_controller
from .experiments import get_experiment
from .params import PlantParams, SensorParams
from .plant import PlantConfig
from .rollout import DIVERGED_CAUSES, RECORD_COLUMNS, Metrics, rollout_jit
from .scenarios import make_batch, scenario_metrics


@dataclass
class SimulationResult:
    summary: dict  # the fields of summary.json
    series: dict  # column name -> (T,) numpy array
    metrics: Metrics


def summary_record(controller: str, experiment: str, payload_kg: float, m: Metrics, **extra) -> dict:
    """The summary.json record of one rollout (SI units in the field names)."""
    rec = {
        "controller": controller,
        "experiment": experiment,
        "payload_kg": float(payload_kg),
        "rms_error_m": float(m.rms_error),
        "max_error_m": float(m.max_error),
        "final_error_m": float(m.final_error),
        "rms_error_ref_m": float(m.rms_error_ref),
        "max_error_ref_m": float(m.max_error_ref),
        "max_abs_u_V": float(m.max_abs_u),
        "saturation_fraction": float(m.saturation_fraction),
        "p1_min_Pa": float(m.p1_min),
        "p1_max_Pa": float(m.p1_max),
        "p2_min_Pa": float(m.p2_min),
        "p2_max_Pa": float(m.p2_max),
        "diverged": bool(m.diverged),
        "diverged_step": int(m.diverged_step),
        "diverged_cause": int(m.diverged_cause),
        "diverged_cause_text": DIVERGED_CAUSES.get(int(m.diverged_cause), "unknown"),
        "du_rms_V": float(m.du_rms),
        # tracking after the start-up window (rollout.SETTLE_S): sample 0's error is the
        # position noise the reference filter starts on, whatever the gains
        "max_error_settled_m": float(m.max_error_settled),
        "rms_error_settled_m": float(m.rms_error_settled),
        # standstill after the move (the experiment's hold window; 0 samples: none)
        "hold_samples": int(m.hold_samples),
        "hold_u_std_V": float(m.hold_u_std),
        "hold_p1_pp_Pa": float(m.hold_p1_pp),
        "hold_p2_pp_Pa": float(m.hold_p2_pp),
        "hold_osc_amp_V": float(m.hold_osc_amp),
        "hold_osc_hz": float(m.hold_osc_hz),
        "hold_osc_floor_V": float(m.hold_osc_floor),
        "hold_pinned_fraction": float(m.hold_pinned_fraction),
    }
    rec.update(extra)
    for k, v in rec.items():  # the rollout freezes a diverged state, so this never fires
        if isinstance(v, float) and not np.isfinite(v):
            raise RuntimeError(f"non-finite metric {k} = {v}: please report this as a bug")
    return rec


def describe_setup(params: PlantParams, config: PlantConfig = PlantConfig(),
                   sensor_params: SensorParams = SensorParams(), Ts: float = 1e-3) -> str:
    """One sentence describing the simulated truth plant, from the actual values (so a
    report never claims a valve or a sample rate it did not simulate)."""
    valve = {0: "ideal valve (xv = u_V)",
             1: f"first-order {params.valve_hz:g} Hz valve",
             2: f"second-order {params.valve_hz:g} Hz valve (zeta {params.valve_zeta:g})"
             }.get(config.valve_order, f"valve of order {config.valve_order}")
    friction = ("Stribeck + viscous friction" if (params.Fc or params.Fs or params.b_v)
                else "no friction")
    sp = sensor_params
    if sp.sigma_x == 0 and sp.sigma_v == 0 and sp.sigma_p == 0:
        noise = "exact measurements"
    else:
        noise = (f"sensor noise ({sp.sigma_x * 1e3:g} mm, {sp.sigma_v * 1e3:g} mm/s below "
                 f"{sp.v_channel_limit:g} m/s, {sp.sigma_p / 1e5:g} bar)")
    return (f"{valve}, {friction}, {noise}, control at {1.0 / Ts:g} Hz, "
            f"{config.n_substeps} RK4 sub-steps per sample")


def default_gains(controller: str):
    return gains_files.load_gains(None, controller)[1]


def build(controller: str, experiment: str, params: PlantParams | None = None, gains=None,
          Ts: float = 1e-3, duration: float | None = None):
    """(controller object, initial state, x_ref) for an experiment."""
    params = params if params is not None else plant_files.load_params()
    gains = gains if gains is not None else default_gains(controller)
    exp = get_experiment(experiment)
    ctrl = make_controller(controller, gains.as_arrays(), params, Ts=Ts)
    x_ref = jnp.asarray(exp.x_ref(Ts, duration))
    s0 = plant.initial_state(params, x0=exp.x0)
    return ctrl, s0, x_ref


def simulate(controller: str = "arc1", experiment: str = "slow-p2p", payload_kg: float = 0.0,
             params: PlantParams | None = None, gains=None, seed: int = 0,
             sensor_params: SensorParams = SensorParams(), config: PlantConfig = PlantConfig(),
             duration: float | None = None, Ts: float = 1e-3) -> SimulationResult:
    """Run one experiment on the truth plant (``params`` with the payload) and return the
    summary, the time series and the metrics. ``params`` defaults to the bundled plant, the
    gains to the bundled default of ``controller``. ``config`` is the truth plant's structure
    (valve order, RK4 sub-steps); for a params.json written by identify use
    ``plant_files.plant_config_from_params(path)`` (its ``model`` block: a second-order valve
    when the identification selected one). The summary records ``valve_order``, ``n_substeps`` and
    ``truth_plant`` (:func:`describe_setup`)."""
    params = params if params is not None else plant_files.load_params()
    ctrl, s0, x_ref = build(controller, experiment, params, gains, Ts, duration)
    noise = sensors.make_noise(jax.random.PRNGKey(seed), x_ref.shape[0])
    truth = params._replace(payload_kg=float(payload_kg))
    hold = get_experiment(experiment).hold_window(duration, Ts)
    series, m = rollout_jit(ctrl, truth, s0, x_ref, noise, sensor_params, config, record=True,
                            hold=hold if hold is not None else (np.inf, np.inf))
    series = np.asarray(series)
    cols = {name: series[:, i] for i, name in enumerate(RECORD_COLUMNS)}
    rec = summary_record(controller, experiment, payload_kg, m, seed=seed,
                         duration_s=float(x_ref.shape[0] * Ts), Ts_s=float(Ts),
                         valve_order=int(config.valve_order),
                         n_substeps=int(config.n_substeps),
                         truth_plant=describe_setup(truth, config, sensor_params, Ts))
    return SimulationResult(summary=rec, series=cols, metrics=m)


def batch_metrics(controller: str, experiment: str, payloads_kg, seeds,
                  params: PlantParams | None = None, gains=None,
                  sensor_params: SensorParams = SensorParams(),
                  config: PlantConfig = PlantConfig(), duration: float | None = None,
                  Ts: float = 1e-3) -> Metrics:
    """Metrics over the outer product payloads x seeds (shape (P, S) per field): the
    scenario batch of :mod:`hydroarc_jax.scenarios`, vmapped."""
    params = params if params is not None else plant_files.load_params()
    gains = gains if gains is not None else default_gains(controller)
    batch, _ = make_batch(params, [experiment], payloads_kg, seeds, horizon_s=duration, Ts=Ts)
    m = _batch_metrics(controller, gains.as_arrays(), params, batch, sensor_params,
                       config=config, Ts=Ts)
    shape = (len(payloads_kg), len(seeds))
    return Metrics(*(jnp.reshape(a, shape) for a in m))


_batch_metrics = jax.jit(scenario_metrics, static_argnames=("controller", "config", "Ts"))
