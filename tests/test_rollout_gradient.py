"""The tuner's gradient (``rollout(checkpoint=True)`` under vmap): equal to the gradient of
the un-checkpointed rollout (another reverse-mode path) to 1e-10 relative and to central
finite differences of the forward pass, on a small batch of the tuner's loss; (slow) equal to
the earlier implementations the benchmark compares against (``benchmarks/variants.py``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import plant_files
from hydroarc_jax.simulate import default_gains
from tuning.gain_space import gains_from_theta
from tuning.loss import batch_loss, make_batch
from tuning.sweep import gain_value

NAMES = ("kp", "k2s", "k3s", "gamma1", "gamma2")


def _problem(horizon_s=0.3):
    params = plant_files.load_params()
    batch, _ = make_batch(params, ["fast-p2p", "sine"], [0.0, 30.0], [0], [{}], horizon_s)
    base = default_gains("arc1").as_arrays()
    theta0 = jnp.log(jnp.asarray([gain_value(base, n) for n in NAMES]))

    def loss(theta, checkpoint):
        value, (_, m) = batch_loss("arc1", gains_from_theta(theta, base, NAMES), params, batch,
                                   checkpoint=checkpoint)
        return value, m

    return loss, theta0


def test_checkpointed_gradient_equals_plain_reverse_mode_and_finite_differences():
    """The tuner's path (``checkpoint=True``) against no checkpoint and central
    differences."""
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


@pytest.mark.slow
def test_stored_substeps_path_equals_plain_checkpoint_and_no_checkpoint():
    """``checkpoint=True`` (sub-step states kept, :func:`hydroarc_jax.rollout._plant_step`),
    the plain ``jax.checkpoint`` of the body and the ``jax.vjp`` sub-step adjoint
    (``benchmarks/variants.py``), and ``False``: the same metrics and the same gradient with
    respect to gains *and* truth-plant parameters (the custom vjp returns the plant's
    cotangents too), for the ideal and the second-order valve."""
    from benchmarks.variants import gradient_variant
    from hydroarc_jax import ArcGains, PlantConfig, PlantParams, SensorParams, plant
    from hydroarc_jax.controllers import make_controller
    from hydroarc_jax.experiments import get_experiment
    from hydroarc_jax.rollout import rollout
    from hydroarc_jax.sensors import make_noise

    p = PlantParams()
    exp = get_experiment("fast-p2p")
    n = 150
    x_ref = jnp.asarray(exp.x_ref())[:n]
    noise = make_noise(jax.random.PRNGKey(3), n)
    s0 = plant.initial_state(p, x0=exp.x0)
    base = ArcGains().as_arrays()

    def metrics(z, checkpoint, config):
        kp, beta_e, kq1 = jnp.exp(z)
        ctrl = make_controller("arc1", base._replace(kp=kp), p)
        truth = p._replace(payload_kg=20.0, beta_e=beta_e, kq1=kq1)
        m = rollout(ctrl, truth, s0, x_ref, noise, SensorParams(), config, record=False,
                    checkpoint=checkpoint)[1]
        return m.rms_error + 0.3 * m.max_error_settled, m

    z0 = jnp.log(jnp.array([19.0, p.beta_e, p.kq1]))
    for order in (0, 2):
        config = PlantConfig(valve_order=order)
        out = {}
        refs = ((False, "stored"),) if order == 0 else ((True, "recompute"),
                                                         (True, "stored_autodiff"))
        for ck, variant in ((True, "stored"),) + refs:
            with gradient_variant(variant):
                (v, m), g = jax.jit(jax.value_and_grad(
                    lambda z, ck=ck: metrics(z, ck, config), has_aux=True))(z0)
            out[ck, variant] = (float(v), m, np.asarray(g))
        (v1, m1, g1), *others = out.values()
        assert np.all(np.isfinite(g1)) and np.all(g1 != 0.0), (order, g1)
        for v2, m2, g2 in others:
            assert np.max(np.abs(g1 - g2)) <= 1e-10 * np.max(np.abs(g2)), (order, g1, g2)
            assert abs(v1 - v2) <= 1e-12 * abs(v2)
            for a, b in zip(jax.tree_util.tree_leaves(m1), jax.tree_util.tree_leaves(m2)):
                a, b = np.asarray(a, float), np.asarray(b, float)
                assert np.all(np.abs(a - b) <= 1e-12 * np.maximum(1.0, np.abs(b))), (order, a, b)


def test_checkpoint_argument_is_checked():
    from hydroarc_jax.rollout import rollout

    with pytest.raises(ValueError, match="checkpoint"):
        rollout(None, None, None, None, None, checkpoint="sometimes")
