"""The controller's nominal parameters from the plant: theta3..theta6 of spec section 2.

The ARC's model compensation runs on the estimates theta_hat; four of its six parameters are
not unknowns of the design but constants of the plant, in the scaled units the ARC computes in
(x3 = p1/Sc3, u = xv/Sc4). From the chamber equation (spec 1.3)

    p1' = beta_e / V1 (-A1 v - Ctm (p1 - p2) - Cem1 (p1 - Pr) + kq1 xv s(Ps - p1))

divided by Sc3, with V1 = Vh1 (1 + Ah1 x1), xv = Sc4 u and s(Ps - p1) = sqrt(Sc3) g3:

    x3' = h1 [theta3 (-A1b x2 + g3 u) - theta4 (x3 - x4) - theta5 (x3 - Prb)]

    theta3 = beta_e kq1 Sc4 / (Vh1 sqrt(Sc3))     (-; about 0.998 with the paper's plant)
    theta4 = Ctm beta_e / Vh1,  theta5 = Cem1 beta_e / Vh1,  theta6 = Cem2 beta_e / Vh1   (1/s)

(the leakage terms need no scaling: Ctm Sc3 (x3 - x4) / Sc3). :func:`nominal_theta` is that
map, and every layer that needs the controller's nominal parameters (the controller itself,
the tuner's start, the gate, the exports, the generated C) gets them through
:func:`theta_box` / :func:`resolve_theta`, so an identified plant reaches the controller.

**Gains files pin or defer.** An entry of ``theta0``, ``theta_min`` or ``theta_max`` for
theta3..theta6 may be NaN in memory (``null``, or left out, in a gains file): "from the
plant". Such entries are resolved against the plant the controller is built on:

* ``theta0[i]``: the nominal value (clipped into the bounds when those are pinned);
* theta3's bounds: ``[THETA3_BOUNDS[0], THETA3_BOUNDS[1]] x nominal``;
* leakage bounds: ``[0, max(LEAK_MAX_FACTOR x nominal, LEAK_MAX_FLOOR)]``;
* a bound from the plant is widened to contain a pinned ``theta0`` (the estimate must start
  inside its box).

A pinned entry (a number) is used as given: files written before this rule keep their law.
See docs/gains_file.md.

Plain arithmetic, no JAX import at module level: the same functions serve the controller in
traced code (``xp=jax.numpy``; leaves may be tracers) and the exports (``xp=numpy``).
"""

from __future__ import annotations

import math

import numpy as np

from ..params import FROM_PLANT
from .scaling import SC3, SC4

#: 0-based indices of theta3..theta6: the entries a gains file may leave to the plant.
PLANT_THETA = (2, 3, 4, 5)
#: theta3's projection bounds from the plant, as multiples of its nominal value. Wide enough
#: for the +-20 % bulk modulus and +-15 % flow gain a commissioning engineer expects.
THETA3_BOUNDS = (0.5, 1.5)
#: Leakage bounds from the plant: [0, max(LEAK_MAX_FACTOR x nominal, LEAK_MAX_FLOOR)] (1/s).
#: The floor is the bound the paper-era gains files pinned, so a plant without identified
#: leakage gets the box it always had.
LEAK_MAX_FACTOR = 2.0
LEAK_MAX_FLOOR = 1.0


def nominal_theta(p) -> tuple:
    """(theta3, theta4, theta5, theta6) of plant ``p`` (a PlantParams; leaves may be tracers)
    in the ARC's scaled units (module doc)."""
    c = p.beta_e / p.Vh1
    return (c * p.kq1 * (SC4 / math.sqrt(SC3)), c * p.Ctm, c * p.Cem1, c * p.Cem2)


def _vec(xp, values):
    return xp.stack([xp.asarray(v, dtype=float) for v in values])


def theta_box(gains, plant, xp=np) -> tuple:
    """``(theta0, theta_min, theta_max)`` of ARC gains on ``plant``: length-6 vectors (``xp``
    arrays) with every entry "from the plant" (NaN) resolved by the rule of the module doc.
    Traceable with ``xp=jax.numpy``: a where per entry, no Python branch on values."""
    t0 = xp.asarray(gains.theta0, dtype=float)
    lo_in = xp.asarray(gains.theta_min, dtype=float)
    hi_in = xp.asarray(gains.theta_max, dtype=float)
    n3, n4, n5, n6 = nominal_theta(plant)
    # theta1, theta2 have no plant value: their own entries stand in (a NaN stays a NaN)
    nom = xp.concatenate([t0[:2], _vec(xp, (n3, n4, n5, n6))])
    lo_d = xp.concatenate([lo_in[:2], _vec(xp, (THETA3_BOUNDS[0] * n3, 0.0, 0.0, 0.0))])
    hi_d = xp.concatenate([hi_in[:2], _vec(xp, [THETA3_BOUNDS[1] * n3] + [
        xp.maximum(LEAK_MAX_FACTOR * n, LEAK_MAX_FLOOR) for n in (n4, n5, n6)])])
    t = xp.where(xp.isnan(t0), nom, t0)
    lo = xp.where(xp.isnan(lo_in), xp.minimum(lo_d, t), lo_in)
    hi = xp.where(xp.isnan(hi_in), xp.maximum(hi_d, t), hi_in)
    theta0 = xp.where(xp.isnan(t0), xp.clip(t, lo, hi), t0)
    return theta0, lo, hi


def from_plant(gains) -> dict:
    """{field: [indices]} of the entries of ``theta0``/``theta_min``/``theta_max`` that are
    "from the plant" (NaN); ``{}`` for gains without theta vectors (PID) or fully pinned."""
    out = {}
    for f in ("theta0", "theta_min", "theta_max"):
        if hasattr(gains, f):
            idx = [int(i) for i in np.flatnonzero(np.isnan(np.asarray(getattr(gains, f),
                                                                      dtype=float)))]
            if idx:
                out[f] = idx
    return out


def resolve_theta(gains, plant):
    """``gains`` with every "from the plant" entry replaced by its value on ``plant`` (plain
    floats): what a target must run, and what an export writes. Gains without theta vectors
    (PID) come back unchanged."""
    if not hasattr(gains, "theta0"):
        return gains
    t0, lo, hi = theta_box(gains, plant, np)
    as_tuple = lambda a: tuple(float(v) for v in np.asarray(a, dtype=float))
    return gains._replace(theta0=as_tuple(t0), theta_min=as_tuple(lo), theta_max=as_tuple(hi))


__all__ = ["PLANT_THETA", "THETA3_BOUNDS", "LEAK_MAX_FACTOR", "LEAK_MAX_FLOOR", "FROM_PLANT",
           "nominal_theta", "theta_box", "from_plant", "resolve_theta"]
