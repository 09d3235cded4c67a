"""The truth plant: cylinder, chambers, valve, friction and end stops (spec section 1).

The state is one array ``[x, v, p1, p2, xv, xv_dot]`` (m, m/s, Pa, Pa, V, V/s); packing it in a
single array keeps the rollout's scan carry small (the CPU runtime pays per array per step).
The right-hand side is pure; :func:`step` integrates one zero-order-hold control period with
fixed-step RK4 sub-steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import jax
import jax.numpy as jnp

from .friction import friction_force
from .geometry import gravity_force, has_gravity, kinematics
from .params import PlantParams
from .valve import spool_derivative, valve_flows

X, V, P1, P2, XV, XVD = range(6)
STATE_SIZE = 6


@dataclass(frozen=True)
class PlantConfig:
    """Static structure of the plant (changing it retraces; values live in PlantParams).

    valve_order: 0 ideal valve (xv = u_V, the design model), 1 first-order lag (default
        truth), 2 second-order.
    n_substeps: RK4 sub-steps per control period.
    geometry: ``q(x, params)``, differentiable, overriding the kind the plant's
        ``params.axis`` names; None (the default) uses the plant's own.
    """

    valve_order: int = 1
    n_substeps: int = 4
    geometry: Optional[Callable] = None


def initial_state(params: PlantParams, x0=0.05, v0=0.0, p1_0=1.5e6, xv0=0.0):
    """Rest state with balanced chamber forces, p2 = p1 A1 / A2 (spec section 6)."""
    p2_0 = p1_0 * params.A1 / params.A2
    return jnp.array([x0, v0, p1_0, p2_0, xv0, 0.0], dtype=float)


def end_stop_force(x, v, params: PlantParams):
    """Stiff spring-damper acting only past the stops, so a bad controller hits a wall."""
    below = x < 0.0
    above = x > params.stroke
    f_below = -params.stop_k * x - params.stop_c * v
    f_above = -params.stop_k * (x - params.stroke) - params.stop_c * v
    return jnp.where(below, f_below, 0.0) + jnp.where(above, f_above, 0.0)


def _rhs(c, u_V, params: PlantParams, config: PlantConfig):
    """d/dt of the state given as a tuple of its six components (see :func:`derivative`).

    Working on components rather than on the packed array lets the RK4 stages of
    :func:`step` run without slicing and re-stacking the state at every stage: under vmap
    each component is one contiguous batch vector and XLA emits fewer, cheaper kernels.
    """
    x, v, p1, p2, xv, xvd = c
    xv_state = xv
    if config.valve_order == 0:
        xv = u_V
    spool = xv + params.valve_offset
    q, dq, d2q = kinematics(x, params, config.geometry)
    J = params.J0 + params.J1
    m_eff = J * dq * dq

    force = (
        p1 * params.A1 - p2 * params.A2 - friction_force(v, params)
        - J * dq * d2q * v * v + params.f_dist + end_stop_force(x, v, params)
    )
    if has_gravity(params):  # static: a plant without a gravity block has no such term
        force = force + gravity_force(q, dq, params)
    acc = force / m_eff

    q1, q2 = valve_flows(spool, p1, p2, params)
    V1 = params.Vh1 + params.A1 * x
    V2 = params.Vh2 - params.A2 * x
    leak_internal = params.Ctm * (p1 - p2)
    dp1 = params.beta_e / V1 * (-params.A1 * v - leak_internal - params.Cem1 * (p1 - params.Pr) + q1)
    dp2 = params.beta_e / V2 * (params.A2 * v + leak_internal - params.Cem2 * (p2 - params.Pr) - q2)
    # Cavitation floor: a gauge pressure cannot go below 0, so its derivative stops there.
    dp1 = jnp.where((p1 <= 0.0) & (dp1 < 0.0), 0.0, dp1)
    dp2 = jnp.where((p2 <= 0.0) & (dp2 < 0.0), 0.0, dp2)

    dxv, dxvd = spool_derivative(u_V, xv_state, xvd, params, config.valve_order)
    return (v, acc, dp1, dp2, dxv, dxvd)


def _unpack(state):
    return tuple(state[i] for i in range(STATE_SIZE))


def derivative(state, u_V, params: PlantParams, config: PlantConfig = PlantConfig()):
    """d(state)/dt for valve command ``u_V`` (V, already saturated by the caller)."""
    return jnp.stack(_rhs(_unpack(state), u_V, params, config))


def _rk4_components(c, u_V, dt, params: PlantParams, config: PlantConfig):
    """:func:`rk4_step` on the component tuple (the same arithmetic)."""
    f = lambda cc: _rhs(cc, u_V, params, config)
    axpy = lambda h, k: tuple(ci + h * ki for ci, ki in zip(c, k))
    k1 = f(c)
    k2 = f(axpy(0.5 * dt, k1))
    k3 = f(axpy(0.5 * dt, k2))
    k4 = f(axpy(dt, k3))
    new = [ci + (dt / 6.0) * (a + 2.0 * b + 2.0 * cc + d)
           for ci, a, b, cc, d in zip(c, k1, k2, k3, k4)]
    # RK4 can overshoot the cavitation floor within a step; clamp like the derivative does.
    new[P1] = jnp.maximum(new[P1], 0.0)
    new[P2] = jnp.maximum(new[P2], 0.0)
    return tuple(new)


def rk4_step(state, u_V, dt, params: PlantParams, config: PlantConfig = PlantConfig()):
    """One classical RK4 step of length ``dt`` with the command held constant."""
    return jnp.stack(_rk4_components(_unpack(state), u_V, dt, params, config))


def step(state, u_V, Ts, params: PlantParams, config: PlantConfig = PlantConfig()):
    """Advance one control period ``Ts`` under zero-order hold of ``u_V`` (saturated here)."""
    u_V = jnp.clip(u_V, -params.u_max, params.u_max)
    dt = Ts / config.n_substeps
    # Sub-steps run on the component tuple inside a rolled inner loop. Measured on CPU
    # (benchmarks/rollout.py, docs/performance.md): rolled beats unrolled at every batch size,
    # and unrolling the component form makes XLA's fusion duplicate work until compilation
    # takes minutes. The sub-step is checkpointed: reverse mode then keeps only the six
    # components per sub-step instead of every RK4 intermediate (~300 arrays), which makes
    # the plant's backward pass about 1.5-2x faster; the forward pass is unchanged.
    body = jax.checkpoint(lambda c, _: (_rk4_components(c, u_V, dt, params, config), None),
                          prevent_cse=False)
    c, _ = jax.lax.scan(body, _unpack(state), None, length=config.n_substeps)
    state = jnp.stack(c)
    if config.valve_order == 0:
        state = state.at[XV].set(u_V)
    return state
