"""Friction of the truth plant (spec 1.2): Stribeck + Coulomb + viscous, smoothed sign."""

import jax.numpy as jnp

from .params import PlantParams


def friction_force(v, params: PlantParams):
    """F_f(v) = [Fc + (Fs - Fc) exp(-(v/vs)^2)] tanh(v/eps_v) + b_v v   (N).

    tanh replaces sign(v) so that the force is smooth through v = 0 (RK4 and gradients need
    it); eps_v = 1e-4 m/s keeps the smoothing far below any speed the controller tracks.
    """
    stribeck = params.Fc + (params.Fs - params.Fc) * jnp.exp(-((v / params.vs) ** 2))
    return stribeck * jnp.tanh(v / params.eps_v) + params.b_v * v
