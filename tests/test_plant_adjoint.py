"""The hand-written adjoint of the RK4 sub-step (``hydroarc_jax.plant_adjoint``, issue 13)
against ``jax.vjp`` of the plant's own code: random states over the stroke and past the end
stops, both flow directions, cavitating chambers, every valve order, the default swing arm
(closed-form q', q'', q''') and a user-supplied geometry (nested jvp)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import plant
from hydroarc_jax.geometry import kinematics, swing_arm_angle
from hydroarc_jax.params import PlantParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.plant_adjoint import geometry_derivatives, rhs_partials, substep_vjp

N = 4000
DT = 1e-3 / 4


def _states(seed=0):
    """(state tuple, command, output cotangent), N rows: positions over the stroke, near and
    past both end stops; both spool signs; pressures over 0 .. Ps with some chambers at 0
    (cavitation floor, including exact ties of the clamp)."""
    rng = np.random.default_rng(seed)
    stroke = PlantParams().stroke
    x = np.concatenate([rng.uniform(0.0, stroke, N // 2),
                        rng.uniform(-0.01, 0.002, N // 4),
                        rng.uniform(stroke - 0.002, stroke + 0.01, N - N // 2 - N // 4)])
    v = rng.normal(0.0, 0.2, N) * (rng.uniform(size=N) < 0.9) + rng.normal(0.0, 1e-4, N)
    p1 = rng.uniform(0.0, 6.9e6, N)
    p2 = rng.uniform(0.0, 6.9e6, N)
    p1[rng.uniform(size=N) < 0.1] = 0.0
    p2[rng.uniform(size=N) < 0.1] = 0.0
    xv = rng.normal(0.0, 4.0, N)
    xvd = rng.normal(0.0, 100.0, N)
    u = rng.normal(0.0, 5.0, N)
    ct = [rng.normal(0.0, s, N) for s in (1.0, 1.0, 1e-6, 1e-6, 1.0, 1e-2)]
    c = tuple(jnp.asarray(a) for a in (x, v, p1, p2, xv, xvd))
    return c, jnp.asarray(u), tuple(jnp.asarray(a) for a in ct)


def _truth():
    # leakage terms nonzero so that their partials are exercised too
    return PlantParams()._replace(payload_kg=20.0, Ctm=2e-12, Cem1=1e-12, Cem2=3e-12,
                                  valve_offset=0.05, f_dist=50.0)


def _close(got, ref, rtol=1e-12):
    got, ref = np.asarray(got), np.asarray(ref)
    # relative to each entry, with a floor at 1e-9 of the largest (cancellation to ~0)
    floor = 1e-9 * np.max(np.abs(ref))
    err = np.abs(got - ref) / np.maximum(np.abs(ref), floor)
    return float(np.max(err))


def _poly_geometry(x, params):
    return 1.2 * x - 0.8 * x * x + 0.5 * x * x * x


CONFIGS = [PlantConfig(valve_order=o) for o in (0, 1, 2)] + [
    PlantConfig(valve_order=1, geometry=_poly_geometry)]


@pytest.mark.parametrize("config", CONFIGS, ids=["ideal", "first", "second", "poly-geometry"])
def test_substep_vjp_equals_jax_vjp(config):
    c, u, ct = _states()
    p = _truth()
    step = jax.jit(lambda cc, uu, w: jax.vjp(
        lambda a, b: plant._rk4_components(a, b, DT, p, config), cc, uu)[1](w))
    ref_c, ref_u = step(c, u, ct)
    got_c, got_u = jax.jit(lambda cc, uu, w: substep_vjp(cc, uu, DT, p, config, w))(c, u, ct)
    for i, (a, b) in enumerate(zip(got_c, ref_c)):
        if np.all(np.asarray(b) == 0.0):
            assert np.all(np.asarray(a) == 0.0), i
            continue
        assert _close(a, b) <= 1e-12, (i, _close(a, b))
    assert _close(got_u, ref_u) <= 1e-12, _close(got_u, ref_u)


@pytest.mark.parametrize("config", CONFIGS, ids=["ideal", "first", "second", "poly-geometry"])
def test_rhs_values_equal_plant_rhs(config):
    c, u, _ = _states(1)
    p = _truth()
    ref = jax.jit(lambda cc, uu: plant._rhs(cc, uu, p, config))(c, u)
    got = jax.jit(lambda cc, uu: rhs_partials(cc, uu, p, config)[0])(c, u)
    for i, (a, b) in enumerate(zip(got, ref)):
        assert np.max(np.abs(np.asarray(a) - np.asarray(b))) <= 1e-13 * (
            np.max(np.abs(np.asarray(b))) + 1e-300), i


def test_swing_arm_closed_form_derivatives():
    p = PlantParams()
    # over the stroke and the rollout's limits (2 cm past each stop; beyond them the rollout
    # counts as diverged), and into the clipped region where the triangle degenerates
    x = jnp.linspace(-0.02, p.stroke + 0.02, 500)
    g1, g2, g3 = geometry_derivatives(x, p)
    _, d1, d2 = kinematics(x, p)
    d3 = jax.jvp(lambda xx: kinematics(xx, p)[2], (x,), (jnp.ones_like(x),))[1]
    assert _close(g1, d1) <= 1e-12 and _close(g2, d2) <= 1e-12 and _close(g3, d3) <= 1e-12
    # the generic path (any geometry) gives the same
    h1, h2, h3 = geometry_derivatives(x, p, lambda xx, pp: swing_arm_angle(xx, pp))
    assert _close(h1, g1) <= 1e-12 and _close(h2, g2) <= 1e-12 and _close(h3, g3) <= 1e-12
    xc = jnp.array([-0.04, -0.035])  # cosine clipped: every derivative 0, as autodiff's
    assert np.all(np.asarray(kinematics(xc, p)[1]) == 0.0)
    assert all(np.all(np.asarray(g) == 0.0) for g in geometry_derivatives(xc, p))


def _boom_truth():
    """A vertical boom: gravity on the arm and the payload (its partials with respect to x)."""
    from hydroarc_jax.axis import Axis, Gravity

    axis = Axis(gravity=Gravity(angle0=np.radians(-20.0), arm_mass=60.0, arm_com=0.9))
    return _truth()._replace(axis=axis)


def _table_truth():
    from hydroarc_jax.axis import Axis

    xs = np.linspace(-0.02, 0.30, 9)
    qs = [float(swing_arm_angle(jnp.asarray(x), PlantParams())) for x in xs]
    grav = _boom_truth().axis.gravity
    return _truth()._replace(axis=Axis(kind="table", table_x=tuple(xs), table_q=tuple(qs),
                                       gravity=grav))


@pytest.mark.parametrize("make", [_boom_truth, _table_truth], ids=["gravity-boom", "table"])
def test_substep_vjp_with_gravity_and_table(make):
    c, u, ct = _states(2)
    p = make()
    config = PlantConfig(valve_order=1)
    step = jax.jit(lambda cc, uu, w: jax.vjp(
        lambda a, b: plant._rk4_components(a, b, DT, p, config), cc, uu)[1](w))
    ref_c, ref_u = step(c, u, ct)
    got_c, got_u = jax.jit(lambda cc, uu, w: substep_vjp(cc, uu, DT, p, config, w))(c, u, ct)
    for i, (a, b) in enumerate(zip(got_c, ref_c)):
        assert _close(a, b) <= 1e-10, (i, _close(a, b))
    assert _close(got_u, ref_u) <= 1e-10, _close(got_u, ref_u)
