"""The reference filter's zero-order-hold discretisation (``reference.discretize``), closed
form, against an independent 50-digit matrix exponential of the augmented system.

The closed form replaced JAX's Pade ``expm`` (issue 13: the export must not start JAX, and
the same function now runs under numpy and under jax.numpy). It is also more accurate: the
Pade result carried errors of 1e-10 .. 3e-8 relative into the small entries (Bd[0] ~ 2e-5 at
wf = 50 rad/s, Ts = 1 ms) and up to 2e-11 into the DC gain; the closed form is within a few
ulps of every entry (measured 2-3e-16 at the default, <= 2.3e-14 next to mu = 2).
"""

from __future__ import annotations

from decimal import Decimal, getcontext

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import reference as R

CASES = [(50.0, 1e-3), (30.0, 1e-3), (80.0, 2e-3), (50.0, 1e-4), (10.0, 0.5),
         (50.0, 0.0399), (50.0, 0.0401), (200.0, 0.01), (5.0, 2.0)]


def _expm_decimal(wf: float, Ts: float, digits: int = 60):
    """exp([[A, B], [0, 0]] Ts) by scaling and squaring a Taylor series in 60-digit decimals:
    an independent reference (no closed form, no float64 rounding)."""
    getcontext().prec = digits
    w, T = Decimal(repr(wf)), Decimal(repr(Ts))
    M = [[Decimal(0)] * 4 for _ in range(4)]
    M[0][1] = M[1][2] = Decimal(1)
    M[2][0], M[2][1], M[2][2], M[2][3] = -w**3, -3 * w**2, -3 * w, w**3
    squarings = 24
    X = [[m * T / Decimal(2) ** squarings for m in row] for row in M]

    def mm(P, Q):
        return [[sum(P[i][k] * Q[k][j] for k in range(4)) for j in range(4)] for i in range(4)]

    E = [[Decimal(int(i == j)) for j in range(4)] for i in range(4)]
    term = [row[:] for row in E]
    for n in range(1, 30):
        term = [[t / n for t in row] for row in mm(term, X)]
        E = [[E[i][j] + term[i][j] for j in range(4)] for i in range(4)]
    for _ in range(squarings):
        E = mm(E, E)
    E = np.array([[float(v) for v in row] for row in E])
    return E[:3, :3], E[:3, 3]


def _rel(got, ref):
    # relative per entry; entries that are zero to ~1e-50 in the reference (at mu = 2 and 3
    # some entries vanish exactly) are compared absolutely against the largest entry
    floor = 1e-15 * np.abs(ref).max()
    return float(np.max(np.abs(got - ref) / np.maximum(np.abs(ref), floor)))


@pytest.mark.parametrize("wf,Ts", CASES)
def test_closed_form_matches_a_high_precision_matrix_exponential(wf, Ts):
    Ad_ref, Bd_ref = _expm_decimal(wf, Ts)
    Ad, Bd = R.discretize(wf, Ts, xp=np)
    assert _rel(Ad, Ad_ref) <= 1e-13, _rel(Ad, Ad_ref)
    assert _rel(Bd, Bd_ref) <= 1e-13, _rel(Bd, Bd_ref)
    # unit DC gain: the constant input xLd = 1 has the fixed point e1 = [1, 0, 0], i.e.
    # Ad e1 + Bd = e1, to a few ulps of each entry (written this way, not through a solve
    # with I - Ad, whose condition number ~ 6/mu^3 would hide the matrices' own accuracy)
    e1 = np.array([1.0, 0.0, 0.0])
    scale = np.maximum(np.abs(Bd), np.abs(Ad[:, 0])) + e1
    assert np.all(np.abs(Ad[:, 0] + Bd - e1) <= 4 * np.finfo(float).eps * scale)


@pytest.mark.parametrize("wf,Ts", CASES[:4])
def test_small_mu_entries_are_within_a_few_ulps(wf, Ts):
    """Bd[0] = 1 - exp(-mu)(1 + mu + mu^2/2) summed as its series: the plain subtraction
    gives ~1e-12 relative here (checked: the test fails with it), the series ~1e-16."""
    Ad_ref, Bd_ref = _expm_decimal(wf, Ts)
    Ad, Bd = R.discretize(wf, Ts, xp=np)
    assert _rel(Bd, Bd_ref) <= 2e-15 and _rel(Ad, Ad_ref) <= 2e-15


def test_numpy_and_jax_agree_to_ulps_and_gradients_are_finite():
    # XLA's exp is its own implementation (and jit may fuse), so jitted JAX and numpy agree
    # to a few ulps, not bit for bit: what the export writes (numpy) and what the simulated
    # controller ran (jit) differ by <= 1e-15 relative
    for wf, Ts in CASES:
        An, Bn = R.discretize(wf, Ts, xp=np)
        Aj, Bj = jax.jit(R.discretize, static_argnums=1)(jnp.asarray(wf), Ts)
        # relative per entry, and normwise where an entry is a near-cancellation (mu/2 - 1
        # at mu ~ 2: XLA contracts it into a fused multiply-add, which keeps mu unrounded:
        # 2.3e-13 where numpy gives 0 at wf = 200, Ts = 0.01, i.e. 4e-15 of the largest entry)
        np.testing.assert_allclose(np.asarray(Aj), An, rtol=4e-15, atol=1e-14 * np.abs(An).max())
        np.testing.assert_allclose(np.asarray(Bj), Bn, rtol=4e-15, atol=1e-14 * np.abs(Bn).max())
        An2, Bn2 = R.filter_matrices(wf, xp=np)
        Aj2, Bj2 = R.filter_matrices(wf)
        np.testing.assert_array_equal(np.asarray(Aj2), An2)
        np.testing.assert_array_equal(np.asarray(Bj2), Bn2)

    def f(w, Ts):
        Ad, Bd = R.discretize(w, Ts)
        return jnp.sum(Ad * jnp.arange(9.0).reshape(3, 3)) + jnp.sum(Bd * jnp.array([1e3, 1, 1e-2]))

    for wf, Ts in ((50.0, 1e-3), (30.0, 0.1), (1e4, 1.0)):  # the last: far past the series
        g = float(jax.grad(f)(wf, Ts))
        assert np.isfinite(g)
        h = 1e-6 * wf
        fd = (float(f(wf + h, Ts)) - float(f(wf - h, Ts))) / (2 * h)
        assert abs(g - fd) <= 1e-6 * max(abs(fd), 1e-9), (wf, Ts, g, fd)
    # vmapped over wf (a gain sweep of the filter bandwidth)
    Av, Bv = jax.vmap(lambda w: R.discretize(w, 1e-3))(jnp.array([30.0, 50.0]))
    np.testing.assert_allclose(np.asarray(Bv[1]), R.discretize(50.0, 1e-3, xp=np)[1],
                               rtol=1e-15)
