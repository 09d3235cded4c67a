"""The ARC law: flow inversion, projection, Lemma 2, alpha2dot_c, and the spec's reference
numbers on the design model, including proof that removing a term breaks them."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hydroarc_jax import ArcGains, PlantConfig, PlantParams, SensorParams, design_model, plant
from hydroarc_jax.controllers import SC3, make_controller
from hydroarc_jax.controllers.arc import flow_gains, invert_load_flow, project, scaled_model
from hydroarc_jax.controllers.nominal import theta_box
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.reference import discretize, filter_matrices, filter_sequence
from hydroarc_jax.rollout import rollout_jit

SM = scaled_model(PlantParams())
finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(QL=st.floats(-5.0, 5.0, **finite), x1=st.floats(0.0, 0.279, **finite),
       p1=st.floats(0.05e6, 6.8e6, **finite), p2=st.floats(0.05e6, 6.8e6, **finite))
def test_flow_inversion_33_satisfies_32_for_both_signs(QL, x1, p1, p2):
    QL = 0.0 if abs(QL) < 1e-9 else QL  # subnormal flows underflow in the division
    x3, x4 = p1 / SC3, p2 / SC3
    u = float(invert_load_flow(jnp.asarray(QL), jnp.asarray(x1), x3, x4, SM))
    h1 = 1.0 / (1.0 + SM.Ah1 * x1)
    h2 = 1.0 / (SM.kv - SM.Ah2 * x1)
    g3, g4 = flow_gains(x3, x4, u >= 0, SM)  # (32) evaluated with the sign of u itself
    assert np.sign(u) == np.sign(QL) or QL == 0.0
    assert float((h1 * g3 + SM.Ac * h2 * g4) * u) == pytest.approx(QL, rel=1e-12, abs=1e-15)


theta_vec = arrays(np.float64, 6, elements=st.floats(-1e6, 1e6, **finite))


@settings(max_examples=200, deadline=None)
@given(tau=theta_vec, gamma=arrays(np.float64, 6, elements=st.floats(0.0, 1e3, **finite)))
def test_projection_keeps_every_estimate_in_its_box(tau, gamma):
    theta, lo, hi = theta_box(ArcGains(), PlantParams())  # theta3..6 from the plant
    for _ in range(5):  # arbitrary adaptation functions, several steps
        theta = np.asarray(project(theta + 1e-3 * gamma * tau, lo, hi))
        assert np.all(theta >= lo) and np.all(theta <= hi)
        tau = -1.7 * tau + 3.0


def _design_setup(experiment="slow-p2p"):
    p = design_model(PlantParams())
    exp = get_experiment(experiment)
    x_ref = jnp.asarray(exp.x_ref())
    return p, x_ref, plant.initial_state(p, x0=exp.x0)


def test_lemma2_initialisation_gives_zero_errors_at_t0():
    p, x_ref, s0 = _design_setup()
    s0 = s0.at[plant.V].set(0.03)  # moving start, so x2hat'(0) and z2 are not trivially 0
    ctrl = make_controller("arc1", ArcGains().as_arrays(), p)
    y0 = jnp.stack([s0[plant.X], s0[plant.V], s0[plant.P1], s0[plant.P2]])
    st0 = ctrl.init(y0)
    ref0 = filter_sequence(ctrl.reference_init(st0, y0), x_ref[:1], ctrl.gains.wf, ctrl.Ts)[0]
    _, _, diag = ctrl.step(st0, y0, ref0)
    assert abs(float(diag["z1"])) < 1e-15
    assert abs(float(diag["z2"])) < 1e-15
    assert abs(float(diag["z3"])) < 1e-12
    assert float(ref0[1]) == 0.03


def test_alpha2dot_c_equals_finite_difference_of_alpha2_along_a_trajectory():
    """With theta^ frozen at the truth on the design model, x2hat' = x2' exactly, so
    alpha2dot_c must be the time derivative of alpha2 along the closed-loop path.

    The reference filter is driven by a zero-order hold of xLd, so the jerk x1d^(3) jumps at
    every sample; the derivative is therefore checked inside the sample interval: from the
    state at t_k, the plant (command held) and the filter (xLd held) are advanced by h and 2h,
    and a second-order one-sided difference of alpha2 is compared with alpha2dot_c at t_k.
    """
    p, x_ref, s0 = _design_setup("fast-p2p")
    x_ref = x_ref[:700]  # acceleration and the start of the 0.3 m/s cruise
    gains = ArcGains(gamma=(0.0,) * 6, theta0=(1.0, 0.0, 1.0, 0.0, 0.0, 0.0)).as_arrays()
    ctrl = make_controller("arc1", gains, p)
    cfg = PlantConfig(valve_order=0)
    y_of = lambda s: s[:4]
    st0 = ctrl.init(y_of(s0))
    refs = filter_sequence(ctrl.reference_init(st0, y_of(s0)), x_ref, gains.wf, ctrl.Ts)
    A, B = filter_matrices(gains.wf)

    def alpha2_at(s, r, xld):
        ref = jnp.concatenate([r, (A[2] @ r + B[2] * xld)[None]])
        _, _, d = ctrl.step(st0, y_of(s), ref)
        PL = (s[plant.P1] - p.A2 / p.A1 * s[plant.P2]) / SC3
        return PL - d["z3"], d["alpha2dot_c"]

    def body(c, inp):
        s, cs = c
        ref, xld = inp
        u, cs, d = ctrl.step(cs, y_of(s), ref)
        a0, a2dot = alpha2_at(s, ref[:3], xld)
        h = 1e-5
        vals = []
        for j in (1, 2):
            Ad, Bd = discretize(gains.wf, j * h)
            s_j = plant.step(s, u, j * h, p, cfg)
            vals.append(alpha2_at(s_j, Ad @ ref[:3] + Bd * xld, xld)[0])
        fd = (-3.0 * a0 + 4.0 * vals[0] - vals[1]) / (2.0 * h)
        return (plant.step(s, u, ctrl.Ts, p, cfg), cs), (fd, a2dot)

    _, (fd, a2dot) = jax.jit(lambda: jax.lax.scan(body, (s0, st0), (refs, x_ref)))()
    fd, a2dot = np.asarray(fd), np.asarray(a2dot)
    scale = np.max(np.abs(a2dot))
    assert scale > 1.0  # the reference really moves alpha2
    assert np.max(np.abs(fd - a2dot)) < 1e-5 * scale  # measured: 2.7e-6 of the scale


def design_max_error_mm(experiment, payload_kg, ablate=()):
    p, x_ref, s0 = _design_setup(experiment)
    ctrl = dataclasses.replace(make_controller("arc1", ArcGains().as_arrays(), p), ablate=ablate)
    _, m = rollout_jit(ctrl, p._replace(payload_kg=payload_kg), s0, x_ref,
                       jnp.zeros((x_ref.shape[0], 4)), SensorParams.ideal(),
                       PlantConfig(valve_order=0), record=False)
    assert not bool(m.diverged)
    return float(m.max_error) * 1e3


# Spec section 6 reference numbers (an independent implementation): max |x - x1d| in mm.
# "Small differences in details move these by a few percent; a factor of two means a bug."
@pytest.mark.parametrize("experiment, payload, ablate, ref_mm", [
    ("slow-p2p", 0.0, (), 0.30),
    ("slow-p2p", 45.0, (), 0.45),
    ("slow-p2p", 0.0, ("alpha2dot_c",), 0.60),
    ("slow-p2p", 45.0, ("adaptation_sign",), 2.7),
    ("fast-p2p", 0.0, (), 1.87),
])
def test_design_model_matches_spec_reference_numbers(experiment, payload, ablate, ref_mm):
    assert design_max_error_mm(experiment, payload, ablate) == pytest.approx(ref_mm, rel=0.05)


# The tracking bounds ARC1 meets on the design model, stated: slow-p2p within 0.35 mm
# (J1 = 0) and 0.50 mm (J1 = 144 kg m^2).
SLOW_BOUND_MM = {0.0: 0.35, 45.0: 0.50}


@pytest.mark.parametrize("payload", [0.0, 45.0])
def test_arc1_tracks_slow_p2p_on_design_model_within_bound(payload):
    assert design_max_error_mm("slow-p2p", payload) < SLOW_BOUND_MM[payload]


@pytest.mark.parametrize("payload, ablate", [(0.0, ("alpha2dot_c",)), (45.0, ("adaptation_sign",))])
def test_the_bound_fails_without_alpha2dot_c_or_with_flipped_adaptation(payload, ablate):
    """The same bound as above, with a term of the law removed: it must be violated."""
    assert design_max_error_mm("slow-p2p", payload, ablate) > SLOW_BOUND_MM[payload]


def test_adaptation_moves_theta1_towards_the_payload():
    """On the design model, 45 kg (theta1 = 0.353): theta1^ falls from 0.7 during travel."""
    from hydroarc_jax.simulate import simulate

    r = simulate("arc1", "slow-p2p", 45.0, params=design_model(PlantParams()),
                 sensor_params=SensorParams.ideal(), config=PlantConfig(valve_order=0))
    assert r.series["theta1_hat"][-1] < 0.69
