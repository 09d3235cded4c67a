"""Rollout: gradients against finite differences, divergence handling, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import ArcGains, PlantConfig, PlantParams, SensorParams, plant
from hydroarc_jax.controllers import make_controller
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.rollout import rollout
from hydroarc_jax.sensors import make_noise
from hydroarc_jax.simulate import batch_metrics, simulate


def _short_fast_p2p(n=600):
    p = PlantParams()
    exp = get_experiment("fast-p2p")
    x_ref = jnp.asarray(exp.x_ref())[:n]
    noise = make_noise(jax.random.PRNGKey(3), n)
    return p, x_ref, noise, plant.initial_state(p, x0=exp.x0)


def test_grad_of_rms_error_matches_central_differences():
    """d RMS / d (kp, k2s, k3s, Gamma_1, Gamma_2, beta_e, kq1) on the full truth plant (valve,
    friction, noise with fixed seeds), 0.6 s of fast-p2p: finite and within 5 % of central
    finite differences (one compiled gradient serves gains and plant parameters)."""
    p, x_ref, noise, s0 = _short_fast_p2p()
    base = ArcGains().as_arrays()

    def rms(z):  # z = log of the gains, then log of the truth's beta_e and kq1
        kp, k2s, k3s, g1, g2, beta_e, kq1 = jnp.exp(z)
        g = base._replace(kp=kp, k2s=k2s, k3s=k3s, gamma=base.gamma.at[0].set(g1).at[1].set(g2))
        ctrl = make_controller("arc1", g, p)
        truth = p._replace(payload_kg=20.0, beta_e=beta_e, kq1=kq1)
        return rollout(ctrl, truth, s0, x_ref, noise, SensorParams(), PlantConfig(),
                       record=False)[1].rms_error

    z0 = jnp.log(jnp.array([19.0, 19.0, 19.0, 0.01, 0.15, p.beta_e, p.kq1]))
    f = jax.jit(rms)
    grad = np.asarray(jax.jit(jax.grad(rms))(z0))
    assert np.all(np.isfinite(grad))
    assert grad[5] != 0.0 and grad[6] != 0.0  # the plant parameters do reach the loss
    h = 1e-4
    fd = np.array([(f(z0.at[i].add(h)) - f(z0.at[i].add(-h))) / (2 * h) for i in range(7)])
    scale = np.max(np.abs(fd))
    assert scale > 0
    for i in range(7):
        # relative 5 % where a component matters; components far below the largest one are
        # compared on the scale of the largest.
        assert abs(grad[i] - fd[i]) <= 0.05 * max(abs(fd[i]), 1e-2 * scale), (i, grad, fd)


def test_divergence_is_flagged_with_its_step_and_metrics_stay_finite():
    """Saturation and the end stops keep even absurd gains bounded (kp = 400 gives 24 mm, not
    a blow-up); what does blow up is an integration the step cannot resolve: an oil 1000x
    stiffer than the paper's makes RK4 at 0.25 ms unstable. The rollout must say so and
    where, and keep every metric finite."""
    p, x_ref, noise, s0 = _short_fast_p2p(1000)
    truth = p._replace(beta_e=3e11)
    _, m = rollout(make_controller("arc1", ArcGains().as_arrays(), p), truth, s0, x_ref, noise,
                   record=False)
    assert bool(m.diverged)
    assert 0 <= int(m.diverged_step) < 1000
    for name, v in m._asdict().items():
        assert np.all(np.isfinite(np.asarray(v, dtype=float))), name


def test_stable_rollout_is_not_flagged():
    r = simulate("arc1", "fast-p2p", duration=1.0)
    assert r.summary["diverged"] is False and r.summary["diverged_step"] == -1
    assert r.summary["max_error_m"] < 5e-3


def test_batch_over_payloads_and_seeds_equals_single_runs():
    m = batch_metrics("arc1", "slow-p2p", [0.0, 45.0], [0, 1], duration=1.0)
    assert m.max_error.shape == (2, 2)
    single = simulate("arc1", "slow-p2p", 45.0, seed=1, duration=1.0).metrics
    assert float(m.max_error[1, 1]) == pytest.approx(float(single.max_error), rel=1e-12)
    assert float(m.rms_error[1, 1]) == pytest.approx(float(single.rms_error), rel=1e-12)
    assert float(m.max_error[0, 1]) != float(m.max_error[1, 1])  # payload matters


def test_pid_defaults_follow_the_classical_procedure():
    from hydroarc_jax.controllers import classical_pid_gains
    from hydroarc_jax.gains_files import load_gains

    ref = classical_pid_gains(PlantParams())
    g = load_gains(None, "pid")[1]
    for name in ("Kp", "Ki", "Kvff"):
        assert getattr(g, name) == pytest.approx(getattr(ref, name), rel=5e-3)
