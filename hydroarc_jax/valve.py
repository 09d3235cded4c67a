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
    s = lambda dp: smooth_signed_sqrt(dp, params.dp_laminar)
    pos = xv >= 0
    q1 = params.kq1 * xv * jnp.where(pos, s(params.Ps - p1), s(p1 - params.Pr))
    q2 = params.kq2 * xv * jnp.where(pos, s(p2 - params.Pr), s(params.Ps - p2))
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
