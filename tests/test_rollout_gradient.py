"""The tuner's gradient (``rollout(checkpoint=True)`` under vmap, issue 13): equal to the
gradient of the un-checkpointed rollout (another reverse-mode path) to 1e-10 relative and to
central finite differences of the forward pass, on a small batch of the tuner's loss."""

import jax
import jax.numpy as jnp
import numpy as np

from hydroarc_jax import io
from hydroarc_jax.simulate import default_gains
from tuning.gain_space import gains_from_theta
from tuning.loss import batch_loss, make_batch
from tuning.sweep import gain_value

NAMES = ("kp", "k2s", "k3s", "gamma1", "gamma2")


def _problem(horizon_s=0.3):
    params = io.load_params()
    batch, _ = make_batch(params, ["fast-p2p", "sine"], [0.0, 30.0], [0], [{}], horizon_s)
    base = default_gains("arc1").as_arrays()
    theta0 = jnp.log(jnp.asarray([gain_value(base, n) for n in NAMES]))

    def loss(theta, checkpoint):
        value, (_, m) = batch_loss("arc1", gains_from_theta(theta, base, NAMES), params, batch,
                                   checkpoint=checkpoint)
        return value, m

    return loss, theta0


def test_checkpointed_gradient_equals_plain_reverse_mode_and_finite_differences():
    loss, theta0 = _problem()
    (v_ck, m_ck), g_ck = jax.jit(jax.value_and_grad(lambda t: loss(t, True), has_aux=True))(theta0)
    (v_pl, m_pl), g_pl = jax.jit(jax.value_and_grad(lambda t: loss(t, False), has_aux=True))(theta0)
    g_ck, g_pl = np.asarray(g_ck), np.asarray(g_pl)
    scale = np.max(np.abs(g_pl))
    assert scale > 0 and np.all(np.isfinite(g_ck))
    assert np.max(np.abs(g_ck - g_pl)) <= 1e-10 * scale, (g_ck, g_pl)
    assert abs(float(v_ck) - float(v_pl)) <= 1e-12 * abs(float(v_pl))
    for a, b in zip(jax.tree_util.tree_leaves(m_ck), jax.tree_util.tree_leaves(m_pl)):
        a, b = np.asarray(a, float), np.asarray(b, float)
        assert np.all(np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.abs(b))), (a, b)

    f = jax.jit(lambda t: loss(t, True)[0])
    # h = 1e-6: with 1e-5 the k2s quotient straddles a kink of the loss (a max error or a
    # clip switches within +-1e-5 of the paper's k2s: the one-sided quotients differ by 3 %),
    # with 1e-6 it does not (the gradient then agrees to 4e-7 relative)
    h = 1e-6
    fd = np.array([(float(f(theta0.at[i].add(h))) - float(f(theta0.at[i].add(-h)))) / (2 * h)
                   for i in range(len(NAMES))])
    # 1e-5 of the largest component: far below any real error (a sign or a missing term is
    # O(1)) and above the difference quotient's noise (about 1e-9 here)
    assert np.max(np.abs(g_ck - fd)) <= 1e-5 * scale, (g_ck, fd)
