"""Axis geometry: joint angle q(x), its derivatives by autodiff, and gravity (spec 1.1).

A geometry is any function ``q(x, params) -> angle`` (rad) that JAX can differentiate; the
plant and the controller only ever see ``q`` through :func:`kinematics`, so a user-supplied
linkage works without hand-derived formulas. Which one a plant uses is the kind its
``params.axis`` names (:mod:`hydroarc_jax.axis`): :func:`axis_angle` dispatches on it, and
``geometry=None`` everywhere below means "the plant's own".
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from .axis import register_pytree
from .params import PlantParams

register_pytree()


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


def linear_position(x, params: PlantParams):
    """The linear kind: the rod drives the load directly, q = x (m)."""
    return x


def table_angle(x, params: PlantParams):
    """The table kind: the natural cubic spline through the measured lever curve.

    Evaluated in the truncated power basis (:class:`~hydroarc_jax.axis.SplineCoefficients`):
    no interval search, so the graph is the same at every x and its derivatives are those of
    the spline's polynomials (continuous q' and q'' across the knots)."""
    s = params.axis.spline()
    u = (x - s.x0) * (1.0 / s.span)
    q = s.c[0] + u * (s.c[1] + u * (s.c[2] + u * s.c[3]))
    for k, d in zip(s.knots, s.d):
        r = jnp.maximum(u - k, 0.0)
        q = q + d * (r * r * r)
    return q


def axis_angle(x, params: PlantParams):
    """q(x) of the kind ``params.axis`` names (the default geometry of plant and controller)."""
    kind = params.axis.kind
    if kind == "swing_arm":
        return swing_arm_angle(x, params)
    if kind == "linear":
        return linear_position(x, params)
    if kind == "table":
        return table_angle(x, params)
    return params.axis.fn(x, params)


def resolve_geometry(geometry, params: PlantParams):
    """The geometry function to use: ``geometry`` if given, else the plant's own kind."""
    if geometry is not None:
        return geometry
    return swing_arm_angle if params.axis.kind == "swing_arm" else axis_angle


def kinematics(x, params: PlantParams, geometry=None):
    """Return (q, dq/dx, d2q/dx2) at displacement ``x``, by forward-mode autodiff of
    ``geometry`` (None: the kind ``params.axis`` names)."""
    geometry = resolve_geometry(geometry, params)
    q_of_x = lambda xx: geometry(xx, params)
    dq_of_x = lambda xx: jax.jvp(q_of_x, (xx,), (jnp.ones_like(xx),))
    (q, dq), (_, d2q) = jax.jvp(dq_of_x, (x,), (jnp.ones_like(x),))
    return q, dq, d2q


def effective_mass(x, params: PlantParams, geometry=None):
    """m_eff(x) = (J0 + J1) (dq/dx)^2, the mass the rod sees (kg)."""
    _, dq, _ = kinematics(x, params, geometry)
    return (params.J0 + params.J1) * dq * dq


def has_gravity(params: PlantParams) -> bool:
    """Whether the plant has a gravity load (a static fact: the axis's gravity block)."""
    return params.axis.gravity is not None


def gravity_force(q, dq, params: PlantParams, payload: bool = True, arm: bool = True):
    """The gravity load on the rod, N (positive pushes the rod out), at joint angle ``q``
    with ``dq = dq/dx``: the generalised force -dU/dx of the potential energy U.

    ``arm``/``payload`` select the parts: the arm's own weight (known to the controller's
    model) and the payload's (unknown, as its mass is). Zero without a gravity block.
    Rotary kinds: ``-g (m_arm r_com + m_payload r) cos(angle0 + sense q) sense dq/dx``;
    linear: ``-g sin(angle0) (J0 + m_payload)`` (dq/dx = 1).
    """
    grav = params.axis.gravity
    if grav is None:
        return jnp.zeros_like(q)
    if params.axis.kind == "linear":
        mass = (params.J0 if arm else 0.0) + (params.J1 if payload else 0.0)
        return -grav.g * math.sin(grav.angle0) * mass * jnp.ones_like(q)
    moment = ((grav.arm_mass * grav.arm_com if arm else 0.0)
              + (params.payload_kg * params.axis.lever if payload else 0.0))
    return -grav.g * moment * jnp.cos(grav.angle0 + grav.sense * q) * (grav.sense * dq)


def gravity_force_dx(q, dq, d2q, params: PlantParams):
    """d(gravity_force)/dx (N/m) of the whole load, for the hand-written plant adjoint."""
    grav = params.axis.gravity
    if grav is None or params.axis.kind == "linear":
        return jnp.zeros_like(q)
    moment = grav.arm_mass * grav.arm_com + params.payload_kg * params.axis.lever
    s = grav.sense
    ang = grav.angle0 + s * q
    return -grav.g * moment * s * (-jnp.sin(ang) * s * dq * dq + jnp.cos(ang) * d2q)
