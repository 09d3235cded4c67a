"""Sensors and the velocity estimator (spec 1.5).

Noise is not drawn here: the rollout feeds one row of standard normals per sample as a scan
input (common random numbers across a batch, reproducible from a seed), and this module
scales it. The velocity channel of the transducer is valid only below ``v_channel_limit``;
above it the controller uses a backward difference of the measured position passed through a
critically damped second-order low-pass (two cascaded exact first-order stages).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .params import SensorParams
from .plant import P1, P2, V, X

N_NOISE = 4  # standard normals per sample: x, v, p1, p2


class SensorState(NamedTuple):
    """[previous measured x, first low-pass stage, second low-pass stage] of the estimator."""

    est: jnp.ndarray


def make_noise(key, n_samples: int):
    """Standard-normal sensor noise for ``n_samples`` samples, shape (n_samples, 4)."""
    return jax.random.normal(key, (n_samples, N_NOISE), dtype=float)


def _raw(state, noise_row, sp: SensorParams):
    x = state[X] + sp.sigma_x * noise_row[0]
    v = state[V] + sp.sigma_v * noise_row[1]
    p1 = state[P1] + sp.sigma_p * noise_row[2]
    p2 = state[P2] + sp.sigma_p * noise_row[3]
    return x, v, p1, p2


def init(state, noise_row, sp: SensorParams):
    """Estimator state at t = 0 (the previous position is the first measurement)."""
    x, v, _, _ = _raw(state, noise_row, sp)
    v0 = jnp.where(jnp.abs(v) < sp.v_channel_limit, v, 0.0)
    return SensorState(jnp.stack([x, v0, v0]))


def measure(sensor_state: SensorState, state, noise_row, sp: SensorParams, Ts: float):
    """Return (y = [x, v, p1, p2] as the controller sees them, new sensor state)."""
    x, v_channel, p1, p2 = _raw(state, noise_row, sp)
    x_prev, f1, f2 = sensor_state.est[0], sensor_state.est[1], sensor_state.est[2]
    a = jnp.exp(-2.0 * jnp.pi * sp.bd_lowpass_hz * Ts)
    diff = (x - x_prev) / Ts
    f1 = a * f1 + (1.0 - a) * diff
    f2 = a * f2 + (1.0 - a) * f1
    v = jnp.where(jnp.abs(v_channel) < sp.v_channel_limit, v_channel, f2)
    return jnp.stack([x, v, p1, p2]), SensorState(jnp.stack([x, f1, f2]))
