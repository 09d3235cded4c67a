"""Hand-written adjoint of one RK4 sub-step of the truth plant.

Reverse mode through the rollout spends most of its time in the backward pass of the RK4
sub-steps: XLA's transposed graph of :func:`hydroarc_jax.plant._rhs` (nested forward-mode
derivatives of the linkage, the smoothed orifice law, friction) is many small kernels. This
module gives the same vector-Jacobian product from hand-derived partial derivatives of the
right-hand side, so that a sub-step's backward pass is one compact set of formulas:

- :func:`rhs_partials` evaluates the right-hand side at a stage state together with the
  nonzero entries of its (sparse, 6 x 7) Jacobian with respect to the state and the
  command; :func:`rhs_transpose` multiplies a cotangent by its transpose;
- :func:`substep_vjp` runs one RK4 sub-step's four stages forward from the stored state at
  its start and the stages' adjoints backward, giving the cotangents of the state and the
  command.

Only the state and the command are done by hand; the cotangents of the truth plant's
parameters keep coming from ``jax.vjp`` (``rollout._substeps_bwd``), which XLA drops when
nothing differentiates the plant (the tuner). Every valve order (0, 1, 2) is supported;
the linkage's q', q'', q''' are closed-form for the swing-arm kind and nested ``jax.jvp``
of any other geometry (the plant's own kind or ``PlantConfig.geometry``); a gravity load
adds its force and its x-derivative.
``tests/test_plant_adjoint.py`` checks everything against ``jax.vjp`` of the plant's code.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .geometry import (gravity_force, gravity_force_dx, has_gravity, kinematics,
                       resolve_geometry, swing_arm_angle)
from .params import PlantParams
from .plant import P1, P2, PlantConfig

_CLIP = 1e-9  # the cosine clip of geometry.swing_arm_angle


def geometry_derivatives(x, params: PlantParams, geometry=None):
    """(q', q'', q''') of the linkage at ``x``: closed form for the swing arm, else three
    nested ``jax.jvp`` of ``geometry`` (None: the kind ``params.axis`` names)."""
    geometry = resolve_geometry(geometry, params)
    if geometry is swing_arm_angle:
        a, b = params.a, params.b
        inv_ab = 1.0 / (a * b)
        L = params.L0 + x
        c = (a * a + b * b - L * L) * (0.5 * inv_ab)
        inside = (c > -1.0 + _CLIP) & (c < 1.0 - _CLIP)
        c = jnp.where(inside, c, 0.0)
        # phi = arccos(c(L)), c' = -L / ab, c'' = -1 / ab, c''' = 0; r = (1 - c^2)^(-1/2)
        c1 = -L * inv_ab
        c2 = -inv_ab
        r = jax.lax.rsqrt(1.0 - c * c)
        r2 = r * r
        r3 = r2 * r
        c1sq = c1 * c1
        g1 = -c1 * r
        g2 = -c2 * r - c * c1sq * r3
        g3 = -(3.0 * c * c1 * c2 + c1sq * c1 + 3.0 * c * c * c1sq * c1 * r2) * r3
        z = jnp.zeros_like(g1)
        return jnp.where(inside, g1, z), jnp.where(inside, g2, z), jnp.where(inside, g3, z)
    q = lambda xx: geometry(xx, params)
    d1 = lambda xx: jax.jvp(q, (xx,), (jnp.ones_like(xx),))[1]
    d2 = lambda xx: jax.jvp(d1, (xx,), (jnp.ones_like(xx),))
    (g1, g2), (_, g3) = jax.jvp(d2, (x,), (jnp.ones_like(x),))
    return g1, g2, g3


def rhs_partials(c, u, p: PlantParams, config: PlantConfig):
    """(k, parts): the right-hand side ``plant._rhs(c, u, p, config)`` (the same formulas,
    equal to rounding) and the partial derivatives :func:`rhs_transpose` needs (a tuple of
    arrays: the Jacobian's nonzero entries with respect to state and command, the rows of
    the pressures zeroed where the cavitation floor holds).

    Written for XLA's CPU backend, where each divide, square root or transcendental with
    several users is a kernel of its own: divisions by parameters are multiplications by
    their reciprocals, 1/sqrt is ``rsqrt``, the orifice law takes one rsqrt and one sqrt."""
    x, v, p1, p2, xv, xvd = c
    order = config.valve_order
    spool = (u if order == 0 else xv) + p.valve_offset
    g1, g2, g3 = geometry_derivatives(x, p, config.geometry)
    J = p.J0 + p.J1
    inv_m = 1.0 / (J * g1 * g1)

    # friction F_f(v) and its derivative (tanh' = (1 + t)(1 - t), as JAX's rule)
    inv_eps = 1.0 / p.eps_v
    inv_vs = 1.0 / p.vs
    t = jnp.tanh(v * inv_eps)
    rv = v * inv_vs
    ex = jnp.exp(-(rv * rv))
    dS = p.Fs - p.Fc
    S = p.Fc + dS * ex
    Ff = S * t + p.b_v * v
    Ff_v = dS * ex * (-2.0 * inv_vs) * rv * t + S * ((1.0 + t) * (1.0 - t)) * inv_eps + p.b_v

    # end stops
    below = x < 0.0
    above = x > p.stroke
    stop = (jnp.where(below, -p.stop_k * x - p.stop_c * v, 0.0)
            + jnp.where(above, -p.stop_k * (x - p.stroke) - p.stop_c * v, 0.0))
    active = jnp.where(below | above, 1.0, 0.0)

    cent = J * g1 * g2
    force = p1 * p.A1 - p2 * p.A2 - Ff - cent * v * v + p.f_dist + stop
    acc = force * inv_m
    acc_x = (-J * (g2 * g2 + g1 * g3) * v * v - p.stop_k * active - 2.0 * cent * acc) * inv_m
    if has_gravity(p):  # static, as in plant._rhs
        q = kinematics(x, p, config.geometry)[0]
        force = force + gravity_force(q, g1, p)
        acc = force * inv_m
        acc_x = (-J * (g2 * g2 + g1 * g3) * v * v - p.stop_k * active - 2.0 * cent * acc
                 + gravity_force_dx(q, g1, g2, p)) * inv_m
    acc_v = (-Ff_v - 2.0 * cent * v - p.stop_c * active) * inv_m

    # orifice flows (valve.valve_flows): s(d) = d r^(-1/4), s'(d) = (d^2 / 2 + w^2) r^(-5/4)
    pos = spool >= 0
    d1 = jnp.where(pos, p.Ps - p1, p1 - p.Pr)
    d2 = jnp.where(pos, p2 - p.Pr, p.Ps - p2)
    w2 = p.dp_laminar * p.dp_laminar
    r1 = d1 * d1 + w2
    r2 = d2 * d2 + w2
    h1 = jax.lax.rsqrt(r1)  # r^(-1/2)
    h2 = jax.lax.rsqrt(r2)
    f1 = jnp.sqrt(h1)  # r^(-1/4)
    f2 = jnp.sqrt(h2)
    s1 = d1 * f1
    s2 = d2 * f2
    ds1 = (0.5 * d1 * d1 + w2) * f1 * (h1 * h1)
    ds2 = (0.5 * d2 * d2 + w2) * f2 * (h2 * h2)
    q1 = p.kq1 * spool * s1
    q2 = p.kq2 * spool * s2

    inv_V1 = 1.0 / (p.Vh1 + p.A1 * x)
    inv_V2 = 1.0 / (p.Vh2 - p.A2 * x)
    n1 = -p.A1 * v - p.Ctm * (p1 - p2) - p.Cem1 * (p1 - p.Pr) + q1
    n2 = p.A2 * v + p.Ctm * (p1 - p2) - p.Cem2 * (p2 - p.Pr) - q2
    dp1 = p.beta_e * inv_V1 * n1
    dp2 = p.beta_e * inv_V2 * n2
    live1 = ~((p1 <= 0.0) & (dp1 < 0.0))  # the cavitation floor zeroes the whole row
    live2 = ~((p2 <= 0.0) & (dp2 < 0.0))
    # the pressure rows, zero where the floor holds: B = d(dp)/dn, X = d(dp)/dx
    B1 = jnp.where(live1, p.beta_e * inv_V1, 0.0)
    B2 = jnp.where(live2, p.beta_e * inv_V2, 0.0)
    X1 = jnp.where(live1, -dp1 * p.A1 * inv_V1, 0.0)
    X2 = jnp.where(live2, dp2 * p.A2 * inv_V2, 0.0)
    dp1 = jnp.where(live1, dp1, 0.0)
    dp2 = jnp.where(live2, dp2, 0.0)
    sgn = jnp.where(pos, 1.0, -1.0)
    Q1 = B1 * (sgn * p.kq1 * spool * ds1)  # -d(dp1)/dp1 through the flow
    Q2 = B2 * (sgn * p.kq2 * spool * ds2)  # -d(dp2)/dp2 through the flow
    S1 = B1 * (p.kq1 * s1)  # d(dp1)/d(spool)
    S2 = B2 * (p.kq2 * s2)  # -d(dp2)/d(spool)

    w = 2.0 * jnp.pi * p.valve_hz
    if order == 1:
        dxv, dxvd = w * (u - xv), jnp.zeros_like(xvd)
    elif order == 2:
        dxv, dxvd = xvd, w * w * (u - xv) - 2.0 * p.valve_zeta * w * xvd
    else:
        dxv, dxvd = jnp.zeros_like(xv), jnp.zeros_like(xvd)
    k = (v, acc, dp1, dp2, dxv, dxvd)
    return k, (acc_x, acc_v, inv_m, X1, X2, B1, B2, Q1, Q2, S1, S2)


def rhs_transpose(parts, ct, p: PlantParams, config: PlantConfig):
    """(ct_c, ct_u): the transposed Jacobian of the right-hand side (``parts`` from
    :func:`rhs_partials` at the stage state) times the cotangent ``ct`` of its value."""
    acc_x, acc_v, inv_m, X1, X2, B1, B2, Q1, Q2, S1, S2 = parts
    order = config.valve_order
    w = 2.0 * jnp.pi * p.valve_hz
    wx, wv, wp1, wp2, wxv, wxvd = ct
    e1 = B1 * wp1
    e2 = B2 * wp2
    wm = wv * inv_m
    ct_x = wv * acc_x + wp1 * X1 + wp2 * X2
    ct_v = wx + wv * acc_v - e1 * p.A1 + e2 * p.A2
    ct_p1 = wm * p.A1 - wp1 * Q1 - e1 * (p.Ctm + p.Cem1) + e2 * p.Ctm
    ct_p2 = -wm * p.A2 + e1 * p.Ctm - e2 * (p.Ctm + p.Cem2) - wp2 * Q2
    ct_spool = wp1 * S1 - wp2 * S2
    if order == 1:
        ct_xv, ct_xvd, ct_u = ct_spool - w * wxv, jnp.zeros_like(wxvd), w * wxv
    elif order == 2:
        ww = w * w
        ct_xv = ct_spool - ww * wxvd
        ct_xvd = wxv - 2.0 * p.valve_zeta * w * wxvd
        ct_u = ww * wxvd
    else:
        ct_xv, ct_xvd, ct_u = jnp.zeros_like(wxv), jnp.zeros_like(wxvd), ct_spool
    return (ct_x, ct_v, ct_p1, ct_p2, ct_xv, ct_xvd), ct_u


def _clamp_factor(y):
    """d max(y, 0) / dy as JAX differentiates it (1/2 at a tie)."""
    return jnp.where(y > 0.0, 1.0, jnp.where(y == 0.0, 0.5, 0.0))


def substep_vjp(c, u, dt, p: PlantParams, config: PlantConfig, ct):
    """Cotangents (of the state tuple ``c``, of ``u``) of ``plant._rk4_components(c, u, dt,
    p, config)`` for the output cotangent ``ct`` (a tuple of six).

    The four stages run forward in a rolled ``lax.scan`` that stores each stage's partial
    derivatives (the loop materialises them once; in straight-line code XLA's CPU fusion
    recomputes every earlier stage's cheap chains inside each later consumer: about twice
    the elementwise operations per sub-step), then the four stage adjoints run
    backward as straight-line code (a second rolled loop there costs more in per-kernel
    overhead than it saves; the measurements are in docs/performance.md)."""
    h = jnp.array([0.5 * dt, 0.5 * dt, dt, 0.0])  # stage i+1 = c + h[i] k_i
    wk = jnp.array([1.0, 2.0, 2.0, 1.0])  # RK4 weights (the sum as in plant._rk4_components)

    def stage(carry, hw):
        s, ksum = carry
        hi, wi = hw
        k, parts = rhs_partials(s, u, p, config)
        nxt = tuple(ci + hi * ki for ci, ki in zip(c, k))
        return (nxt, (ksum[0] + wi * k[P1], ksum[1] + wi * k[P2])), parts

    z = jnp.zeros_like(c[P1])
    (_, ksum), parts = jax.lax.scan(stage, (tuple(c), (z, z)), (h, wk))
    g = list(ct)
    for j, i in enumerate((P1, P2)):
        g[i] = g[i] * _clamp_factor(c[i] + (dt / 6.0) * ksum[j])
    g = tuple(g)

    def back(carry, i):
        w_next, acc, acc_u = carry
        b = (dt / 6.0, dt / 3.0, dt / 3.0, dt / 6.0)[i]
        hi = (0.5 * dt, 0.5 * dt, dt)[i] if i < 3 else None
        a = (tuple(b * gi for gi in g) if hi is None
             else tuple(b * gi + hi * wi for gi, wi in zip(g, w_next)))
        w, cu = rhs_transpose(jax.tree_util.tree_map(lambda q: q[i], parts), a, p, config)
        return w, tuple(ai + wi for ai, wi in zip(acc, w)), acc_u + cu

    carry = (None, g, jnp.zeros_like(u))
    for i in (3, 2, 1, 0):
        carry = back(carry, i)
    _, ct_c, ct_u = carry
    return ct_c, ct_u

