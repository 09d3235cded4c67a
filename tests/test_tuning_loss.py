"""The tuning loss: formula, batch layout, objectives, and its gradient against finite
differences through the full truth plant (valve, friction, noise)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import gains_files, plant_files, sensors
from hydroarc_jax.params import ArcGains, SensorParams
from hydroarc_jax.rollout import Metrics
from tuning.gain_space import GainSpace
from tuning.loss import (TRUTH_CONFIG, LossWeights, aggregate, batch_loss, make_batch, parse_objective,
                         per_scenario_loss, perturbation_set)
from tuning.tune import _value_and_grad

PARAMS = plant_files.load_params()


def _metrics(**kw):
    base = dict(rms_error=0.0, max_error=0.0, final_error=0.0, rms_error_ref=0.0,
                max_error_ref=0.0, max_abs_u=0.0, saturation_fraction=0.0, p1_min=1e6,
                p1_max=2e6, p2_min=1e6, p2_max=2e6, diverged=False, diverged_step=-1,
                du_rms=0.0)
    base.update(kw)
    # the loss measures tracking from the settle window on; here both are the same
    base.setdefault("max_error_settled", base["max_error"])
    base.setdefault("rms_error_settled", base["rms_error"])
    return Metrics(**{k: jnp.asarray(v) for k, v in base.items()})


def test_loss_uses_the_settled_errors_unless_told_otherwise():
    m = _metrics(rms_error=2e-3, max_error=3e-3, rms_error_settled=1e-3, max_error_settled=1e-3)
    assert float(per_scenario_loss(m, 6.9e6)) == pytest.approx(2.0, rel=1e-12)
    raw = float(per_scenario_loss(m, 6.9e6, LossWeights(settled=False)))
    assert raw == pytest.approx(5.0, rel=1e-12)


def test_per_scenario_loss_formula():
    w = LossWeights()
    m = _metrics(rms_error=0.5e-3, max_error=2e-3, du_rms=1.5, saturation_fraction=0.1,
                 p1_min=0.4e5, p2_max=7.4e6, diverged=True)
    got = float(per_scenario_loss(m, 6.9e6, w))
    # by hand: 0.5 + 2 + 0.2*1.5 + 2*0.1 + 1*((1e5-0.4e5) + (7.4e6-6.9e6))/1e6 + 10
    want = 0.5 + 2.0 + w.chatter * 1.5 + w.saturation * 0.1 + (0.6e5 + 0.5e6) / 1e6 + 10.0
    assert got == pytest.approx(want, rel=1e-12)
    clean = _metrics(rms_error=1e-3, max_error=1e-3)
    assert float(per_scenario_loss(clean, 6.9e6, w)) == pytest.approx(2.0, rel=1e-12)


def test_objectives():
    losses = jnp.asarray([3.0, 1.0, 7.0, 5.0, 2.0])
    assert float(aggregate(losses, parse_objective("mean"))) == pytest.approx(3.6)
    assert float(aggregate(losses, parse_objective("worst"))) == 7.0
    # cvar:0.4 of 5 scenarios = mean of the worst 2
    assert float(aggregate(losses, parse_objective("cvar:0.4"))) == pytest.approx(6.0)
    assert float(aggregate(losses, parse_objective("cvar:1"))) == pytest.approx(3.6)
    for bad in ("median", "cvar:0", "cvar:1.5", "cvar:x"):
        with pytest.raises(ValueError):
            parse_objective(bad)


def test_batch_layout_and_common_random_numbers():
    perts = perturbation_set({"beta_e": 0.2, "kq": 0.05})
    assert perts == [{}, {"beta_e": 0.8, "kq": 0.95}, {"beta_e": 1.2, "kq": 1.05}]
    batch, labels = make_batch(PARAMS, ["fast-p2p", "sine"], [0.0, 45.0], [3, 4], perts,
                               horizon_s=0.05)
    assert len(labels) == 2 * 2 * 3 * 2 == batch.x_ref.shape[0]
    assert batch.noise.shape == (24, 50, 4)
    for i, lab in enumerate(labels):
        assert float(batch.truth.payload_kg[i]) == lab["payload_kg"]
        mult = lab["perturbation"]
        assert float(batch.truth.beta_e[i]) == pytest.approx(PARAMS.beta_e * mult.get("beta_e", 1))
        assert float(batch.truth.kq2[i]) == pytest.approx(PARAMS.kq2 * mult.get("kq", 1))
        # the same seed gives the same noise in every scenario (common random numbers)
        want = sensors.make_noise(jax.random.PRNGKey(lab["seed"]), 50)
        np.testing.assert_array_equal(np.asarray(batch.noise[i]), np.asarray(want))
        x0 = 0.05 if lab["experiment"] == "fast-p2p" else 0.15
        assert float(batch.state0[i, 0]) == x0


def _tiny():
    """The tuner's gradient on tests/test_tuning_methods.py's tiny problem (fast-p2p, 0.3 s,
    0 kg, one seed, nominal plant): the same compiled program."""
    from tuning.config import ScenarioConfig
    from tuning.problem import TuningProblem

    scen = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(0.0,), seeds=(1,),
                          perturbations=({},), horizon_s=0.3)
    space = GainSpace.create("arc1", ArcGains())
    prob = TuningProblem.create("arc1", PARAMS, space, scen)
    # multipliers on every constraint, so the gradient also runs through the constraints
    lam = np.linspace(0.5, 1.5, prob.cset.size)

    def vg(theta, mu=10.0):
        (value, _), grad = prob.value_and_grad(np.asarray(theta), lam, mu)
        return float(value), np.asarray(grad)

    return space, vg


def test_gradient_matches_central_differences():
    """d L / d log(gains) of the augmented Lagrangian (objective + constraints) by reverse
    mode through the checkpointed scan vs central differences through the full truth plant."""
    space, vg = _tiny()
    theta = space.initial_theta()
    _, grad = vg(theta)
    h = 1e-5
    fd = np.array([(vg(theta + h * e)[0] - vg(theta - h * e)[0]) / (2 * h)
                   for e in np.eye(space.size)])
    assert np.all(np.isfinite(grad)) and np.max(np.abs(grad)) > 0
    # Central differences have O(h^2) truncation and ~eps*|f|/h rounding (~1e-10 here); a max
    # reduction switching its argmax inside +-h would show up as an O(1) mismatch.
    np.testing.assert_allclose(grad, fd, rtol=2e-4, atol=1e-6 * np.max(np.abs(fd)))


def _tiny_legacy():
    """The unconstrained loss's gradient (tuning.tune._value_and_grad: the benchmarks')."""
    batch, _ = make_batch(PARAMS, ["fast-p2p"], [45.0], [1], [{}], horizon_s=0.3)
    space = GainSpace.create("arc1", ArcGains())
    base = type(space.base)(*(jnp.asarray(v) for v in space.base))

    def vg(theta, checkpoint=True):
        (value, _), grad = _value_and_grad(
            jnp.asarray(theta), base, batch, PARAMS, SensorParams(), controller="arc1",
            names=space.names, weights=LossWeights(), objective=("mean", 1.0),
            config=TRUTH_CONFIG, checkpoint=checkpoint, Ts=1e-3)
        return float(value), np.asarray(grad)

    return space, vg


@pytest.mark.slow
def test_checkpoint_same_gradient_less_memory():
    """jax.checkpoint on the scan body changes memory, not the derivative."""
    space, vg = _tiny_legacy()
    theta = space.initial_theta()
    np.testing.assert_allclose(vg(theta, True)[1], vg(theta, False)[1], rtol=1e-9, atol=1e-12)
    batch, _ = make_batch(PARAMS, ["fast-p2p"], [45.0], [1], [{}], horizon_s=0.3)

    def temp_bytes(checkpoint):
        f = jax.jit(jax.grad(lambda th: batch_loss(
            "arc1", space.to_gains(th), PARAMS, batch, checkpoint=checkpoint)[0]))
        return f.lower(jnp.asarray(theta)).compile().memory_analysis().temp_size_in_bytes

    assert temp_bytes(True) < 0.2 * temp_bytes(False)


def test_loss_is_finite_when_the_loop_goes_bad():
    """Absurd gains (saturating bang-bang control) still give a finite value: every term is
    bounded by the frozen-state metrics."""
    space, vg = _tiny()
    bad, _ = vg(np.log([300.0, 300.0, 300.0, 100.0, 100.0]))
    good, _ = vg(space.initial_theta())
    assert math.isfinite(bad) and bad > good


def test_gain_space_rejects_bad_settings():
    with pytest.raises(ValueError, match="valid"):
        GainSpace.create("arc1", ArcGains(), ["kp", "bogus"])
    with pytest.raises(ValueError, match="0 < lo < hi"):
        GainSpace.create("arc1", ArcGains(), ["kp"], {"kp": (50.0, 10.0)})
    with pytest.raises(ValueError, match="outside its bounds"):
        GainSpace.create("arc1", ArcGains(), ["kp"], {"kp": (30.0, 40.0)})
    with pytest.raises(ValueError, match="> 0"):  # Kd = 0 cannot start in log space
        GainSpace.create("pid", gains_files.load_gains(None, "pid")[1], ["Kd"])
    space = GainSpace.create("arc1", ArcGains(), ["kp", "gamma2"], {"kp": (5.0, 40.0)})
    g = space.to_gains(jnp.log(jnp.asarray([20.0, 0.5])))
    assert float(g.kp) == pytest.approx(20.0) and float(g.gamma[1]) == pytest.approx(0.5)
    assert float(g.gamma[0]) == 0.01 and float(g.k2s) == 19.0
    np.testing.assert_allclose(space.clip(np.log([100.0, 1e3])), np.log([40.0, 100.0]))
