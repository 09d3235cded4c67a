"""The closed-loop rollout: one ``lax.scan`` over control periods.

Per period: measure (noise row from the scan input), control (reference row from the scan
input), integrate the plant over Ts with RK4 sub-steps, update the running metrics. The carry
is four small arrays (plant state, sensor state, controller state, metric accumulators) plus
the divergence step. Metrics are accumulated in the carry, so a tuning loss needs no stacked
time series (``record=False``); ``record=True`` also returns the series for plots and CSV.

A step whose new state is not finite or leaves physical limits marks the rollout diverged at
that step and freezes the state there: every metric stays finite, the flag and the step are
reported, and nothing downstream sees a NaN.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import plant, sensors
from .numerics import safe_sqrt
from .params import PlantParams, SensorParams
from .plant import P1, P2, V, X, XV, PlantConfig
from .reference import filter_sequence

RECORD_COLUMNS = (
    "t", "x", "v", "p1", "p2", "xv", "u_V", "x1d", "xLd", "theta1_hat", "theta2_hat", "v_meas",
)


class Metrics(NamedTuple):
    """Scalar results of one rollout (SI). Errors are x - x1d on the true position;
    ``*_ref`` errors are against the unfiltered xLd."""

    rms_error: jnp.ndarray
    max_error: jnp.ndarray
    final_error: jnp.ndarray
    rms_error_ref: jnp.ndarray
    max_error_ref: jnp.ndarray
    max_abs_u: jnp.ndarray
    saturation_fraction: jnp.ndarray
    p1_min: jnp.ndarray
    p1_max: jnp.ndarray
    p2_min: jnp.ndarray
    p2_max: jnp.ndarray
    diverged: jnp.ndarray
    diverged_step: jnp.ndarray  # -1 when the rollout stayed finite and within limits
    du_rms: jnp.ndarray = 0.0  # RMS of the command increments u_V[k] - u_V[k-1] (V): chatter


# accumulator layout
(_SE2, _MAXE, _SER2, _MAXER, _MAXU, _NSAT, _P1MIN, _P1MAX, _P2MIN, _P2MAX, _LASTE, _DU2,
 _UPREV) = range(13)


def _init_acc(s0):
    big = jnp.inf
    return jnp.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, big, -big, big, -big, 0.0, 0.0, 0.0]).at[
        jnp.array([_P1MIN, _P1MAX, _P2MIN, _P2MAX])
    ].set(jnp.stack([s0[P1], s0[P1], s0[P2], s0[P2]]))


#: Horizons above this many steps are checkpointed in chunks (see :func:`rollout`).
TWO_LEVEL_CHECKPOINT_STEPS = 4096


def _checkpoint_chunk(n: int) -> int:
    """Chunk length for two-level checkpointing of an n-step scan: the divisor of n closest
    to sqrt(n), or 1 (one level) for short horizons or when n has no divisor near sqrt(n)."""
    if n <= TWO_LEVEL_CHECKPOINT_STEPS:
        return 1
    root = int(n**0.5)
    for d in range(root, max(root // 4, 1), -1):
        if n % d == 0:
            return d
    return 1


def within_limits(state, params: PlantParams):
    """The rollout counts as diverged once the state leaves these physical limits."""
    ok = jnp.all(jnp.isfinite(state))
    ok &= (state[X] > -0.02) & (state[X] < params.stroke + 0.02)
    ok &= jnp.abs(state[V]) < 5.0
    ok &= (state[P1] < 5.0 * params.Ps) & (state[P2] < 5.0 * params.Ps)
    return ok


def rollout(controller, truth: PlantParams, state0, x_ref, noise,
            sensor_params: SensorParams = SensorParams(), config: PlantConfig = PlantConfig(),
            record: bool = True, checkpoint: bool = False):
    """Simulate the closed loop.

    Args:
      controller: an ``ArcController`` or ``PidController`` (a pytree: gains are leaves).
      truth: the plant that is simulated (payload, perturbed parameters ...).
      state0: initial plant state, ``plant.initial_state(...)``.
      x_ref: (T,) desired trajectory xLd at the control samples.
      noise: (T, 4) standard normals for the sensors (zeros for exact measurements).
      record: also return the (T, len(RECORD_COLUMNS)) time series.
      checkpoint: wrap the scan body in ``jax.checkpoint`` so reverse-mode differentiation
        stores only the small carry per step and recomputes the step on the way back
        (memory O(T * carry) instead of O(T * every intermediate), about one extra forward).

    Returns (series or None, Metrics). Pure; jit and vmap it (see :func:`rollout_jit`).
    """
    Ts = controller.Ts
    sp = sensor_params
    sens0 = sensors.init(state0, noise[0], sp)
    y0, _ = sensors.measure(sens0, state0, noise[0], sp, Ts)
    ctrl0 = controller.init(y0)
    refs = filter_sequence(controller.reference_init(ctrl0, y0), x_ref, controller.gains.wf, Ts)
    n = x_ref.shape[0]
    u_max = truth.u_max

    def body(carry, inp):
        s, sens, ctrl, acc, div_step = carry
        k, ref, xld, nz = inp
        y, sens_new = sensors.measure(sens, s, nz, sp, Ts)
        u_V, ctrl_new, _ = controller.step(ctrl, y, ref)
        u_V = jnp.where(jnp.isfinite(u_V), u_V, 0.0)
        s_new = plant.step(s, u_V, Ts, truth, config)

        # Divergence: flag the first bad step and freeze everything from there on.
        bad = ~within_limits(s_new, truth) | (div_step >= 0)
        div_step = jnp.where((div_step < 0) & bad, k, div_step)
        s_new = jnp.where(bad, s, s_new)
        ctrl_new = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), ctrl, ctrl_new)

        e = s[X] - ref[0]
        e_ref = s[X] - xld
        acc = acc.at[_SE2].add(e * e).at[_MAXE].max(jnp.abs(e))
        acc = acc.at[_SER2].add(e_ref * e_ref).at[_MAXER].max(jnp.abs(e_ref))
        acc = acc.at[_MAXU].max(jnp.abs(u_V)).at[_NSAT].add(
            (jnp.abs(u_V) >= 0.999 * u_max).astype(float))
        acc = acc.at[_P1MIN].min(s_new[P1]).at[_P1MAX].max(s_new[P1])
        acc = acc.at[_P2MIN].min(s_new[P2]).at[_P2MAX].max(s_new[P2]).at[_LASTE].set(e)
        du = u_V - acc[_UPREV]
        acc = acc.at[_DU2].add(du * du).at[_UPREV].set(u_V)

        out = None
        if record:
            th = controller.estimates(ctrl)
            out = jnp.stack([k * Ts, s[X], s[V], s[P1], s[P2], s[XV], u_V, ref[0], xld,
                             th[0], th[1], y[1]])
        return (s_new, sens_new, ctrl_new, acc, div_step), out

    if checkpoint:
        body = jax.checkpoint(body, prevent_cse=False)
    carry0 = (state0, sens0, ctrl0, _init_acc(state0), jnp.array(-1))
    steps = jnp.arange(n)
    inputs = (steps, refs, x_ref, noise)
    chunk = _checkpoint_chunk(n) if checkpoint and not record else 1
    if chunk > 1:
        # Two-level checkpointing for long horizons: reverse mode keeps one carry per chunk
        # of ``chunk`` steps plus one per step of the chunk being differentiated, instead of
        # one per step (16 s at batch 256: about 1 GB less), for one more forward pass.
        # Same operations in the same order, so the same numbers.
        split = lambda a: a.reshape((n // chunk, chunk) + a.shape[1:])
        run_chunk = jax.checkpoint(lambda c, xs: (jax.lax.scan(body, c, xs)[0], None),
                                   prevent_cse=False)
        (_, _, _, acc, div_step), series = jax.lax.scan(
            run_chunk, carry0, jax.tree_util.tree_map(split, inputs))
    else:
        (_, _, _, acc, div_step), series = jax.lax.scan(body, carry0, inputs)
    metrics = Metrics(
        rms_error=safe_sqrt(acc[_SE2] / n, floor=1e-30),
        max_error=acc[_MAXE],
        final_error=jnp.abs(acc[_LASTE]),
        rms_error_ref=safe_sqrt(acc[_SER2] / n, floor=1e-30),
        max_error_ref=acc[_MAXER],
        max_abs_u=acc[_MAXU],
        saturation_fraction=acc[_NSAT] / n,
        p1_min=acc[_P1MIN], p1_max=acc[_P1MAX], p2_min=acc[_P2MIN], p2_max=acc[_P2MAX],
        diverged=div_step >= 0,
        diverged_step=div_step,
        du_rms=safe_sqrt(acc[_DU2] / n, floor=1e-30),
    )
    return series, metrics


rollout_jit = jax.jit(rollout, static_argnames=("config", "record", "checkpoint"))
