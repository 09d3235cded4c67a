"""Reference trajectories and the 3rd-order reference filter (spec section 3, (36)-(37)).

The desired trajectory ``xLd`` is shaped by ``(s + wf)^3`` into x1d and its first three
derivatives. The filter is linear, so it runs as its own cheap scan before the closed loop
and enters the loop as a scan input; only its initial state depends on the plant (Lemma 2).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def filter_matrices(wf):
    """Continuous (A, B) of x1d''' = wf^3 (xLd - x1d) - 3 wf^2 x1d' - 3 wf x1d''."""
    wf = jnp.asarray(wf, dtype=float)
    z, o = jnp.zeros_like(wf), jnp.ones_like(wf)
    A = jnp.stack([
        jnp.stack([z, o, z]),
        jnp.stack([z, z, o]),
        jnp.stack([-wf**3, -3.0 * wf**2, -3.0 * wf]),
    ])
    B = jnp.stack([z, z, wf**3])
    return A, B


def discretize(wf, Ts):
    """Exact zero-order-hold discretisation (Ad, Bd) at sample time Ts (matrix exponential)."""
    A, B = filter_matrices(wf)
    M = jnp.zeros((4, 4), dtype=float).at[:3, :3].set(A).at[:3, 3].set(B)
    E = jax.scipy.linalg.expm(M * Ts)
    return E[:3, :3], E[:3, 3]


def filter_sequence(r0, x_ref, wf, Ts):
    """Run the filter from state r0 = [x1d, x1d', x1d''] over the samples of ``x_ref``.

    Returns (T, 4): x1d, x1d', x1d'', x1d''' at each sample (before the update with that
    sample's xLd, i.e. what the controller uses at that instant).
    """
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
