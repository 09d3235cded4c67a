"""Swing-arm geometry: joint angle q(x) and its derivatives by autodiff (spec 1.1).

A geometry is any function ``q(x, params) -> angle`` (rad) that JAX can differentiate; the
plant and the controller only ever see ``q`` through :func:`kinematics`, so a user-supplied
linkage works without hand-derived formulas.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .params import PlantParams


def swing_arm_angle(x, params: PlantParams):
    """Default linkage: triangle with sides a, b and the cylinder length L = L0 + x.

    phi(L) = arccos((a^2 + b^2 - L^2) / (2 a b)),  q(x) = phi(L0 + x) - phi(L0).
    The cosine is clipped just inside (-1, 1) so that a state driven past the end stops
    cannot produce a NaN angle or an infinite derivative.
    """
    a, b = params.a, params.b

    def phi(L):
        c = (a * a + b * b - L * L) / (2.0 * a * b)
        return jnp.arccos(jnp.clip(c, -1.0 + 1e-9, 1.0 - 1e-9))

    return phi(params.L0 + x) - phi(params.L0)


def kinematics(x, params: PlantParams, geometry=swing_arm_angle):
    """Return (q, dq/dx, d2q/dx2) at displacement ``x``, by forward-mode autodiff of ``geometry``."""
    q_of_x = lambda xx: geometry(xx, params)
    dq_of_x = lambda xx: jax.jvp(q_of_x, (xx,), (jnp.ones_like(xx),))
    (q, dq), (_, d2q) = jax.jvp(dq_of_x, (x,), (jnp.ones_like(x),))
    return q, dq, d2q


def effective_mass(x, params: PlantParams, geometry=swing_arm_angle):
    """m_eff(x) = (J0 + J1) (dq/dx)^2, the mass the rod sees (kg)."""
    _, dq, _ = kinematics(x, params, geometry)
    return (params.J0 + params.J1) * dq * dq
