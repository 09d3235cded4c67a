"""Servovalve: orifice flows (spec 1.4) and spool dynamics."""

from __future__ import annotations

import jax.numpy as jnp

from .numerics import smooth_signed_sqrt
from .params import PlantParams


def valve_flows(xv, p1, p2, params: PlantParams):
    """Flows (Q1 into the cap side, Q2 out of the rod side), m^3/s, for spool position ``xv`` (V).

    xv >= 0 connects chamber 1 to supply and chamber 2 to return; xv < 0 the other way round.
    Both branches are finite everywhere, so a plain ``where`` is gradient-safe here.
    """
    pos = xv >= 0
    # Select the pressure drop first, then take one smoothed root per orifice: the same
    # value as selecting between two roots, at half the (costly) fractional powers.
    dp1 = jnp.where(pos, params.Ps - p1, p1 - params.Pr)
    dp2 = jnp.where(pos, p2 - params.Pr, params.Ps - p2)
    q1 = params.kq1 * xv * smooth_signed_sqrt(dp1, params.dp_laminar)
    q2 = params.kq2 * xv * smooth_signed_sqrt(dp2, params.dp_laminar)
    return q1, q2


def spool_derivative(u_V, xv, xv_dot, params: PlantParams, order: int):
    """(xv', xv'') of the spool. order 0: ideal (handled by the caller), 1: first-order lag at
    ``valve_hz``, 2: second order with damping ``valve_zeta``."""
    w = 2.0 * jnp.pi * params.valve_hz
    if order == 1:
        return w * (u_V - xv), jnp.zeros_like(xv_dot)
    if order == 2:
        return xv_dot, w * w * (u_V - xv) - 2.0 * params.valve_zeta * w * xv_dot
    return jnp.zeros_like(xv), jnp.zeros_like(xv_dot)
