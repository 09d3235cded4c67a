"""Gradient-safe elementary functions (the double-``where`` pattern).

``jnp.sqrt(x)`` has an infinite derivative at 0 and a NaN one below it; under ``jnp.where``
the unused branch still propagates NaN into the gradient (0 * inf = NaN). Each function here
evaluates the dangerous operation only on a safe substitute value, so both the value and the
gradient stay finite wherever the result is used.
"""

import jax.numpy as jnp


def safe_sqrt(x, floor=1e-12):
    """sqrt(max(x, floor)) with a finite gradient everywhere (zero below ``floor``)."""
    ok = x > floor
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), jnp.sqrt(floor))


def safe_div(num, den, eps=1e-12):
    """num / den with |den| kept away from 0 (sign preserved), finite gradient."""
    small = jnp.abs(den) < eps
    den_safe = jnp.where(small, jnp.where(den < 0, -eps, eps), den)
    return num / den_safe


def smooth_signed_sqrt(dp, width):
    """s(dp) = dp / (dp^2 + width^2)^(1/4): sign(dp) sqrt(|dp|) far from 0, linear near it.

    The orifice law's sqrt has an infinite slope at dp = 0; this laminar-like blend keeps the
    plant's Jacobian (and so RK4 and the gradients) bounded. It is the spec's section-6 choice.
    """
    # sqrt(sqrt(.)) rather than ** 0.25: XLA lowers a fractional power to exp(0.25 log(.)),
    # several times dearer than two square roots; the two agree to an ulp or so.
    return dp / jnp.sqrt(jnp.sqrt(dp * dp + width * width))
