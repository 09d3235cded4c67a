"""Synthetic constant-velocity test logs from a known truth plant (``hydroarc synth-logs``).

Each run is what a user would log on the real arm: the closed loop (the core's controller,
ARC1 by default, on the truth plant with its first-order valve) tracks a trapezoidal-velocity
move, accelerating, holding a constant speed and decelerating, at 1 kHz; the logged x, p1, p2
are the noisy measurements the controller itself saw (spec 1.5 noise), ``u`` the command it
sent. One vmapped rollout simulates every run (one compile).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from hydroarc_jax import gains_files, jsonfiles, plant, plant_files, sensors
from hydroarc_jax.controllers import make_controller
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.reference import trapezoid
from hydroarc_jax.rollout import RECORD_COLUMNS, rollout

from identification.logs import Log, log_to_csv

# the test program (which runs, which truth) is plain data: its own module, re-exported here
from .run_plan import DEFAULT_SPEEDS, RunPlan, default_truth, plan_runs  # noqa: F401

@partial(jax.jit, static_argnames=("config",))
def _run_all(ctrl, truth, s0, x_refs, noise, sensor_params, config):
    """Every run at once: the closed-loop rollout vmapped over (start, reference, noise).
    Module level, with the plant as an argument, so another truth reuses the compilation."""
    one = lambda s, xr, nz: rollout(ctrl, truth, s, xr, nz, sensor_params, config, record=True)
    return jax.vmap(one)(s0, x_refs, noise)


#: What identification estimates: the nominal model of a synthetic test takes these from the
#: bundled plant, not from the truth (the user's controller does not know them yet).
UNKNOWN_TO_THE_MODEL = ("kq1", "kq2", "beta_e", "Fc", "Fs", "vs", "b_v", "valve_hz",
                        "valve_offset", "Ctm", "Cem1", "Cem2")


def nominal_model(truth: PlantParams) -> PlantParams:
    """The model the synthetic tests' controller is designed on: the bundled plant for the
    paper's arm; for another axis its own geometry, inertia and cylinder (known from the
    drawings) with the bundled plant's values of what identification is about to estimate."""
    bundled = plant_files.load_params()
    if truth.axis == bundled.axis:
        return bundled
    return truth._replace(**{k: getattr(bundled, k) for k in UNKNOWN_TO_THE_MODEL})


def simulate_runs(truth: PlantParams, runs, seed: int = 0, controller: str = "arc1",
                  gains=None, sensor_params: SensorParams = SensorParams(),
                  config: PlantConfig = PlantConfig(), Ts: float = 1e-3,
                  model: PlantParams | None = None) -> list[Log]:
    """Closed-loop runs on ``truth``; returns logs with the measured x, p1, p2 and the command.

    The controller is designed on ``model`` (default: the bundled plant, not the truth: the
    user's controller does not know the parameters that are about to be identified).
    """
    model = model if model is not None else nominal_model(truth)
    gains = gains if gains is not None else gains_files.load_gains(None, controller)[1]
    ctrl = make_controller(controller, gains.as_arrays(), model._replace(payload_kg=truth.payload_kg), Ts)
    n = int(round(max(r.duration for r in runs) / Ts))
    t = np.arange(n) * Ts
    x_refs = np.stack([trapezoid(t, r.x_start, r.x_end, r.speed, r.accel, r.t_start) for r in runs])
    s0 = jnp.stack([plant.initial_state(truth, x0=r.x_start) for r in runs])
    key = jax.random.PRNGKey(seed)
    noise = jax.vmap(lambda i: sensors.make_noise(jax.random.fold_in(key, i), n))(jnp.arange(len(runs)))

    series, metrics = _run_all(ctrl, truth, s0, jnp.asarray(x_refs), noise, sensor_params, config)
    series, noise = np.asarray(series), np.asarray(noise)
    col = {c: i for i, c in enumerate(RECORD_COLUMNS)}
    sp = sensor_params
    logs = []
    for i, r in enumerate(runs):
        if bool(metrics.diverged[i]):
            raise RuntimeError(f"synthetic run {r.name} diverged at step {int(metrics.diverged_step[i])}")
        m = int(round(r.duration / Ts))
        s, nz = series[i, :m], noise[i, :m]
        # The measurement the controller saw at row k is the state at t_k plus that row's
        # noise (sensors._raw); u is the command it then held until t_{k+1}.
        logs.append(Log(
            path=f"{r.name}.csv", t=s[:, col["t"]],
            x=s[:, col["x"]] + sp.sigma_x * nz[:, 0],
            p1=s[:, col["p1"]] + sp.sigma_p * nz[:, 2],
            p2=s[:, col["p2"]] + sp.sigma_p * nz[:, 3],
            u=s[:, col["u_V"]],
            metadata={"synthetic": True, "run": r.name, "direction": r.direction,
                      "speed_mps": r.speed, "payload_kg": float(truth.payload_kg),
                      "controller": controller, "seed": seed},
        ))
    return logs


def synth_logs(out_dir=None, seed: int = 0, truth: PlantParams | None = None,
               speeds=DEFAULT_SPEEDS, controller: str = "arc1", noise: bool = True,
               hold_s: float = 1.5, accel: float = 1.5) -> list[Log]:
    """Generate the synthetic constant-velocity test set (``hydroarc synth-logs``).

    Args:
      out_dir: folder for one CSV per run plus ``truth.json``; ``None`` writes nothing.
      seed: seed of the sensor noise.
      truth: the plant that generates the data (default :func:`default_truth`).
      speeds: the constant speeds (m/s), each run once extending and once retracting.
      noise: sensor noise of spec 1.5 (``False``: exact measurements).
    Returns the logs (SI arrays), in the order written.
    """
    truth = truth if truth is not None else default_truth()
    runs = plan_runs(speeds, stroke=truth.stroke, hold_s=hold_s, accel=accel)
    sp = SensorParams() if noise else SensorParams.ideal()
    logs = simulate_runs(truth, runs, seed=seed, controller=controller, sensor_params=sp)
    if out_dir is not None:
        out = Path(out_dir)
        texts = {}
        for lg in logs:
            header = {"note": "SYNTHETIC data from hydroarc synth-logs (not a measurement)"}
            texts[out / lg.path] = log_to_csv(lg, header)
        truth_doc = dict(
            synthetic=True,
            provenance={"source": "hydroarc synth-logs: the truth plant the synthetic logs were "
                        "generated from", "seed": seed, "controller": controller,
                        "speeds_mps": list(speeds), "noise": bool(noise)},
        )
        for p, text in texts.items():
            jsonfiles.write_atomic(p, text)
        plant_files.save_params(out / "truth.json", truth, **truth_doc)
        for lg in logs:
            lg.path = str(out / lg.path)
    return logs
