"""The valve-aware ARC (arc1v): the extra step removes the valve-lag limit on the gains, its
du_d/dt is the derivative of the ARC command (a one-sided finite difference inside a sample
interval agrees; dropping it breaks the result), and it tolerates +-30 % of valve bandwidth.

Numbers are from the default plant (10 Hz first-order valve, friction) on fast-p2p cut to
2.5 s (the move ends at 1.07 s; the hold window is 1.57 .. 2.5 s).
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import gains_files, plant, plant_files
from hydroarc_jax.controllers import ArcValveController, make_controller
from hydroarc_jax.controllers.arc import SC3, SC4, scaled_model
from hydroarc_jax.controllers.arc_valve import arc_gains_of
from hydroarc_jax.controllers.registry import gain_names, get_gain, set_gains
from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.params import ArcGains, ArcValveGains, SensorParams, design_model
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.reference import discretize, filter_matrices, filter_sequence
from hydroarc_jax.rollout import rollout
from hydroarc_jax.scenarios import make_batch

P = plant_files.load_params()
HORIZON = 2.5
HIGH = dict(kp=50.0, k2s=50.0, k3s=50.0)  # the first experiment


@partial(jax.jit, static_argnames=("name", "opts"))
def _metrics(name, gains, batch, sp, opts=()):
    ctrl = make_controller(name, gains, P, **dict(opts))

    def one(truth, s0, x_ref, noise):
        return rollout(ctrl, truth, s0, x_ref, noise, sp, PlantConfig(), record=False)[1]

    return jax.vmap(one)(batch.truth, batch.state0, batch.x_ref, batch.noise)


def _batch(payloads, perturbations=({},), seeds=(1,)):
    return make_batch(P, ["fast-p2p"], payloads, seeds, perturbations, horizon_s=HORIZON)[0]


def _np(m):
    return {k: np.asarray(v) for k, v in m._asdict().items()}


# -- registry and gains files --------------------------------------------------------------

def test_registry_and_gains_file():
    name, g, _ = gains_files.load_gains(None, "arc1v")
    assert name == "arc1v" and isinstance(g, ArcValveGains)
    assert {"k4", "deriv_hz"} <= set(gain_names("arc1v"))
    assert gain_names("arc1v")[:len(gain_names("arc1"))] == gain_names("arc1")
    assert get_gain(set_gains(g, {"k4": 42.0, "gamma2": 0.02}), "k4") == 42.0
    assert arc_gains_of(g) == ArcGains(**{f: getattr(g, f) for f in ArcGains._fields})
    bad = gains_files.gains_document("arc1v", g)["gains"] | {"k4": 0.0}
    with pytest.raises(InputError, match="k4"):
        gains_files.gains_from_dict("arc1v", bad)
    c = make_controller("arc2v", g.as_arrays(), P)
    assert isinstance(c, ArcValveController) and c.arc.variant == "arc2"
    with pytest.raises(TypeError):
        make_controller("arc1", ArcGains(), P, noise="raw")


# -- du_d/dt is the derivative of the command ----------------------------------------------

def test_command_rate_matches_a_one_sided_difference_inside_a_sample_interval():
    """On the design model, with the controller's model exact (theta1 = 1 at 0 kg, theta2 = 0,
    theta3 the plant's own value, adaptation off) and the true spool at the observer's
    value, du_d/dt along the model derivatives equals (u_d(t + h) - u_d(t)) / h, the truth
    plant and the continuous reference filter (xLd held) advanced by h inside the period."""
    truth = design_model(P)
    th3 = truth.beta_e * truth.kq1 * SC4 / (truth.Vh1 * np.sqrt(SC3))
    g = ArcValveGains(gamma=(0.0,) * 6, theta0=(1.0, 0.0, th3, 0.0, 0.0, 0.0),
                      **HIGH).as_arrays()
    ctrl = make_controller("arc1v", g, truth, noise="raw")
    exp = get_experiment("fast-p2p")
    x_ref = jnp.asarray(exp.x_ref())[:330]  # stop during the acceleration
    s0 = plant.initial_state(truth, x0=exp.x0)
    c0 = ctrl.init(s0[:4])
    refs = filter_sequence(ctrl.reference_init(c0, s0[:4]), x_ref, g.wf, ctrl.Ts)

    def body(carry, ref):
        s, c = carry
        u, c2, _ = ctrl.step(c, s[:4], ref)
        return (plant.step(s, u, ctrl.Ts, truth), c2), None

    (s, c), _ = jax.lax.scan(body, (s0, c0), refs[:-1])
    ref, xld = refs[-1], x_ref[-1]
    assert abs(float(s[1])) > 0.05 and abs(float(s[4] - c.xv_hat)) < 1e-9

    ydot = ctrl.model_rates(c.arc, s[:4], s[4])
    A, B = filter_matrices(g.wf)
    r = ref[:3]
    ref_dot = jnp.concatenate([ref[1:], (A[2] @ (A @ r + B * xld))[None]])
    u_d, du_d = ctrl.command_rate(c.arc, s[:4], ref, ydot, ref_dot)
    assert float(u_d) == pytest.approx(float(ctrl.desired_command(c.arc, s[:4], ref)))

    h = 2e-6
    s_h = plant.rk4_step(s, c.xv_hat, h, truth, PlantConfig())  # valve command held
    M = jnp.zeros((4, 4)).at[:3, :3].set(A).at[:3, 3].set(B)
    r_h = (jax.scipy.linalg.expm(M * h) @ jnp.concatenate([r, xld[None]]))[:3]
    ref_h = jnp.concatenate([r_h, (A[2] @ r_h + B[2] * xld)[None]])
    fd = (ctrl.desired_command(c.arc, s_h[:4], ref_h) - u_d) / h
    assert abs(float(du_d)) > 10.0  # V/s: a real derivative, not a trivial zero
    assert float(du_d) == pytest.approx(float(fd), rel=2e-3)


def test_reference_rate_is_the_slope_of_the_sampled_filter():
    """For a ramp xLd the sampled rows change by exactly reference_rate * Ts per period (the
    within-period jerk would be wrong by wf^3 v Ts / 2)."""
    g = ArcValveGains().as_arrays()
    ctrl = make_controller("arc1v", g, P)
    Ts = ctrl.Ts
    x_ref = 0.05 + 0.3 * Ts * jnp.arange(400)
    refs = filter_sequence(jnp.array([0.05, 0.3, 0.0]), x_ref, g.wf, Ts)
    k = 300
    rate, xld = ctrl.reference_rate(refs[k], x_ref[k - 1], 1.0)
    assert float(xld) == pytest.approx(float(x_ref[k]), abs=1e-12)
    np.testing.assert_allclose(np.asarray(rate), np.asarray((refs[k + 1] - refs[k]) / Ts),
                               rtol=1e-6, atol=1e-6)
    assert abs(float(refs[k, 3]) - 0.0) > 10.0  # the sampled jerk itself is offset
    Ad, Bd = discretize(g.wf, Ts)
    np.testing.assert_allclose(np.asarray(Ad @ refs[k, :3] + Bd * x_ref[k]),
                               np.asarray(refs[k + 1, :3]), rtol=1e-12)


# -- the valve-lag limit -------------------------------------------------------------------

def test_valve_step_removes_the_valve_lag_limit_on_exact_sensors():
    """kp = k2s = k3s = 50 (paper adaptation rates), exact sensors, 0 and 15 kg: the plain
    ARC1 saturates most of the time in a valve limit cycle; arc1v (k4 = 100) tracks to
    below 0.5 mm with little saturation and, at 0 kg, a quiet standstill. Dropping du_d/dt
    (the lead through the valve lag) brings the limit cycle back."""
    b = _batch([0.0, 15.0])
    ideal = SensorParams.ideal()
    arc = _np(_metrics("arc1", ArcGains(**HIGH).as_arrays(), b, ideal))
    gv = ArcValveGains(k4=100.0, **HIGH).as_arrays()
    v = _np(_metrics("arc1v", gv, b, ideal))
    assert np.all(arc["saturation_fraction"] > 0.5), arc["saturation_fraction"]
    assert arc["hold_u_std"][0] > 3.0 and arc["hold_osc_amp"][0] > 3.0
    assert not np.any(v["diverged"])
    assert np.all(v["max_error"] < 0.5e-3), v["max_error"]
    assert np.all(v["saturation_fraction"] < 0.05), v["saturation_fraction"]
    assert v["hold_u_std"][0] < 0.1
    ab = _np(_metrics("arc1v", gv, b, ideal, opts=(("ablate", ("du_d",)),)))
    assert ab["saturation_fraction"][0] > 0.5 and ab["hold_u_std"][0] > 3.0
    assert ab["max_error"][0] > 5 * v["max_error"][0]


# -- valve bandwidth mismatch --------------------------------------------------------------

def test_default_gains_stable_and_quiet_with_the_valve_at_0_7_and_1_3_times():
    """The bundled arc1v gains, spec noise, 0, 7.5 and 45 kg, the real valve at 1x, 0.7x and
    1.3x the observer's bandwidth: no divergence, standstill command std within the
    commissioning limit (0.4 V) and no oscillation; below 2 mm up to 7.5 kg at every valve,
    and at 45 kg (an infeasible move: the error is the saturated braking) within 1.3x of the
    nominal valve's error.
    (7.5 kg with the slow valve is where a small k4 or a slow derivative-path filter
    limit-cycles: 5 V at k4 = 10, deriv_hz = 10.)"""
    g = gains_files.load_gains(None, "arc1v")[1].as_arrays()
    perts = ({}, {"valve_hz": 0.7}, {"valve_hz": 1.3})
    b = _batch([0.0, 7.5, 45.0], perts)
    m = _np(_metrics("arc1v", g, b, SensorParams()))
    e = m["max_error"].reshape(3, 3)  # payload x perturbation
    assert not np.any(m["diverged"])
    assert np.all(m["hold_u_std"] < 0.4), m["hold_u_std"]
    assert np.all(m["hold_osc_amp"] < 0.15), m["hold_osc_amp"]
    assert np.all(e[:2] < 2.0e-3), e
    assert np.all(e[2] < 1.3 * e[2, 0]), e
