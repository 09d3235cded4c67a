"""Reference trajectories and the 3rd-order reference filter (spec section 3, (36)-(37)).

The desired trajectory ``xLd`` is shaped by ``(s + wf)^3`` into x1d and its first three
derivatives. The filter is linear, so it runs as its own cheap scan before the closed loop
and enters the loop as a scan input; only its initial state depends on the plant (Lemma 2).
"""

from __future__ import annotations

import numpy as np

# jax is imported inside the functions that trace (``filter_sequence``, the default ``xp``):
# the export writes the filter's matrices with numpy and must not start JAX.


def _jnp():
    import jax.numpy as jnp

    return jnp


def filter_matrices(wf, xp=None):
    """Continuous (A, B) of x1d''' = wf^3 (xLd - x1d) - 3 wf^2 x1d' - 3 wf x1d''.

    ``xp``: the array namespace (default jax.numpy; ``numpy`` for code that runs without JAX).
    """
    xp = xp if xp is not None else _jnp()
    wf = xp.asarray(wf, dtype=float)
    z, o = xp.zeros_like(wf), xp.ones_like(wf)
    A = xp.stack([
        xp.stack([z, o, z]),
        xp.stack([z, z, o]),
        xp.stack([-wf**3, -3.0 * wf**2, -3.0 * wf]),
    ])
    B = xp.stack([z, z, wf**3])
    return A, B


#: Below this mu = wf Ts, Bd[0] = 1 - exp(-mu)(1 + mu + mu^2/2) is summed as its series
#: (the subtraction would lose digits: at mu = 0.05 the result is 2e-5 of the terms).
_SERIES_MU = 2.0
_SERIES_TERMS = 30  # the series' remainder at mu = 2 is below 1e-20 of its sum


def discretize(wf, Ts, xp=None):
    """Exact zero-order-hold discretisation (Ad, Bd) of the filter at sample time ``Ts``.

    Closed form instead of a matrix exponential: the filter's three poles all sit at -wf, so
    with N = A + wf I (nilpotent, N^3 = 0) exp(A T) = exp(-mu) (I + T N + T^2 N^2 / 2),
    mu = wf T, written out entry by entry below (each column is the free response from a
    unit initial state: x1d, x1d', x1d''). The filter's DC gain is one, so the constant
    input xLd = 1 has the fixed point e1 and Bd = (I - Ad) e1; its first entry is the series
    exp(-mu) sum_{k>=3} mu^k / k! for small mu. Every entry is accurate to a few ulps, where
    a Pade matrix exponential carries an error of ~1e-15 of the largest entry into the small
    ones (Bd[0] ~ 2e-5) and into the DC gain (cond(I - Ad) ~ 3e5). Differentiable in wf and
    Ts (the series branch is guarded so that its gradient stays finite for any mu).
    ``xp``: the array namespace (default jax.numpy; ``numpy`` runs it without JAX).
    """
    xp = xp if xp is not None else _jnp()
    lam = xp.asarray(wf, dtype=float)
    T = xp.asarray(Ts, dtype=float)
    mu = lam * T
    E = xp.exp(-mu)
    Ad = xp.stack([
        xp.stack([E * (1.0 + mu + 0.5 * mu * mu), E * T * (1.0 + mu), E * (0.5 * T * T)]),
        xp.stack([-E * lam * (0.5 * mu * mu), E * (1.0 + mu - mu * mu),
                  E * T * (1.0 - 0.5 * mu)]),
        xp.stack([E * lam * lam * mu * (0.5 * mu - 1.0), E * lam * mu * (mu - 3.0),
                  E * (1.0 - 2.0 * mu + 0.5 * mu * mu)]),
    ])
    small = mu < _SERIES_MU
    ms = xp.where(small, mu, 0.0)  # double where: the series never sees a large mu
    tail = xp.ones_like(ms)
    for k in range(_SERIES_TERMS, 3, -1):  # Horner: 1 + mu/4 (1 + mu/5 (1 + ...))
        tail = 1.0 + ms / k * tail
    b0 = xp.where(small, E * (ms * ms * ms / 6.0) * tail,
                  1.0 - E * (1.0 + mu + 0.5 * mu * mu))
    Bd = xp.stack([b0, E * lam * (0.5 * mu * mu), E * lam * lam * mu * (1.0 - 0.5 * mu)])
    return Ad, Bd


def filter_sequence(r0, x_ref, wf, Ts):
    """Run the filter from state r0 = [x1d, x1d', x1d''] over the samples of ``x_ref``.

    Returns (T, 4): x1d, x1d', x1d'', x1d''' at each sample (before the update with that
    sample's xLd, i.e. what the controller uses at that instant).
    """
    import jax
    import jax.numpy as jnp

    Ad, Bd = discretize(wf, Ts)
    A, B = filter_matrices(wf)

    def body(r, xld):
        jerk = A[2] @ r + B[2] * xld
        return Ad @ r + Bd * xld, jnp.concatenate([r, jerk[None]])

    _, out = jax.lax.scan(body, r0, x_ref)
    return out


def trapezoid(t, x_start, x_end, v_max, a_max, t_start):
    """Position of a trapezoidal-velocity move (numpy; precomputed outside traced code)."""
    t = np.asarray(t, dtype=float) - t_start
    dist = abs(x_end - x_start)
    sgn = np.sign(x_end - x_start)
    t_acc = v_max / a_max
    if a_max * t_acc**2 > dist:  # triangular profile: never reaches v_max
        t_acc = np.sqrt(dist / a_max)
        v_max = a_max * t_acc
    d_acc = 0.5 * a_max * t_acc**2
    t_cruise = (dist - 2 * d_acc) / v_max
    t_total = 2 * t_acc + t_cruise
    s = np.where(
        t <= 0, 0.0,
        np.where(
            t < t_acc, 0.5 * a_max * t**2,
            np.where(
                t < t_acc + t_cruise, d_acc + v_max * (t - t_acc),
                np.where(t < t_total, dist - 0.5 * a_max * (t_total - t) ** 2, dist),
            ),
        ),
    )
    return x_start + sgn * s
