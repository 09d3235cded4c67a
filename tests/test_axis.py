"""Axis kinds (swing arm, linear, measured lever table, callable), the payload lever arm and
gravity: the geometry against references (scipy's spline, finite differences, closed forms),
gravity against hand-computed torques, and the plant file's geometry/gravity blocks."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from hydroarc_jax import plant
from hydroarc_jax import plant_files as io
from hydroarc_jax.axis import J1_PER_KG, Axis, Gravity, cubic_spline
from hydroarc_jax.errors import InputError
from hydroarc_jax.geometry import axis_angle, gravity_force, kinematics, swing_arm_angle
from hydroarc_jax.params import PlantParams

G = 9.80665


def _table_axis(n=12, **kw):
    xs = np.linspace(-0.01, 0.29, n)
    qs = 0.9 * xs + 1.5 * xs**2 - 2.0 * xs**3 + 0.05 * np.sin(20 * xs)
    return Axis(kind="table", table_x=tuple(xs), table_q=tuple(qs), **kw), xs, qs


def test_table_spline_matches_scipy_cubic_spline_and_its_derivatives():
    axis, xs, qs = _table_axis()
    p = PlantParams(axis=axis)
    ref = CubicSpline(xs, qs)  # not-a-knot ends
    x = np.concatenate([np.linspace(0.0, 0.279, 301), xs[1:-1]])  # knots included
    q, dq, d2q = jax.vmap(lambda xx: kinematics(xx, p))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(q), ref(x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(dq), ref(x, 1), rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(np.asarray(d2q), ref(x, 2), rtol=1e-8, atol=1e-9)


def test_table_derivatives_by_autodiff_match_finite_differences():
    axis, _, _ = _table_axis(7)
    p = PlantParams(axis=axis)
    x = np.linspace(0.01, 0.27, 23)
    h = 1e-6
    q = lambda xx: np.asarray(jax.vmap(lambda a: axis_angle(a, p))(jnp.asarray(xx)))
    _, dq, d2q = (np.asarray(a) for a in jax.vmap(lambda xx: kinematics(xx, p))(jnp.asarray(x)))
    np.testing.assert_allclose(dq, (q(x + h) - q(x - h)) / (2 * h), rtol=1e-7)
    np.testing.assert_allclose(d2q, (q(x + h) - 2 * q(x) + q(x - h)) / h**2, rtol=2e-3)


def test_three_point_table_is_scipys_cubic_spline():
    xs, qs = (0.0, 0.15, 0.3), (0.0, 0.2, 0.25)
    p = PlantParams(axis=Axis(kind="table", table_x=xs, table_q=qs))
    x = np.linspace(0, 0.3, 31)
    q = jax.vmap(lambda a: axis_angle(a, p))(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(q), CubicSpline(xs, qs, bc_type="natural")(x),
                               atol=1e-14)


def test_spline_is_c2_across_its_knots():
    s = cubic_spline(tuple(np.linspace(0, 1, 6)), (0.0, 0.3, 0.2, 0.7, 0.4, 1.0))
    p = PlantParams(axis=Axis(kind="table", table_x=tuple(np.linspace(0, 1, 6)),
                              table_q=(0.0, 0.3, 0.2, 0.7, 0.4, 1.0)))
    for k in s.knots:
        lo, hi = jnp.asarray(k - 1e-9), jnp.asarray(k + 1e-9)
        a, b = kinematics(lo, p), kinematics(hi, p)
        for i in range(3):
            assert abs(float(a[i]) - float(b[i])) < 1e-6, (k, i)


def test_a_table_sampled_from_the_swing_arm_reproduces_its_effective_mass():
    xs = np.linspace(-0.01, 0.29, 121)  # 2.5 mm apart: the spline error in dq/dx ~ h^3
    qs = [float(swing_arm_angle(jnp.asarray(x), PlantParams())) for x in xs]
    tab = PlantParams(axis=Axis(kind="table", table_x=tuple(xs), table_q=tuple(qs)))
    x = jnp.linspace(0.0, 0.279, 50)
    m_ref = jax.vmap(lambda a: kinematics(a, PlantParams())[1])(x)
    m_tab = jax.vmap(lambda a: kinematics(a, tab)[1])(x)
    np.testing.assert_allclose(np.asarray(m_tab), np.asarray(m_ref), rtol=1e-4)


def test_linear_and_callable_kinds():
    lin = PlantParams(J0=350.0, payload_kg=20.0, axis=Axis(kind="linear"))
    q, dq, d2q = kinematics(jnp.asarray(0.1), lin)
    assert (float(q), float(dq), float(d2q)) == (0.1, 1.0, 0.0)
    assert lin.J1 == 20.0  # the payload's mass: the moving mass is J0 + payload
    cal = PlantParams(axis=Axis(kind="callable", fn=lambda x, p: 2.0 * x + x * x))
    _, dq, d2q = kinematics(jnp.asarray(0.1), cal)
    assert abs(float(dq) - 2.2) < 1e-15 and float(d2q) == 2.0


def test_payload_lever_arm():
    assert PlantParams(payload_kg=45.0).J1 == 45.0 * J1_PER_KG == 144.0  # the paper's
    p = PlantParams(payload_kg=10.0, axis=Axis(payload_arm=1.5))
    assert p.J1 == pytest.approx(22.5, rel=1e-15)


@pytest.mark.parametrize("angle_deg", [0.0, 90.0, 30.0])
def test_gravity_torque_against_hand_computation(angle_deg):
    """Arm horizontal (0 deg): the full weight moment; vertical (90 deg): none."""
    m_arm, r_com, m_pay, r = 60.0, 0.7, 20.0, 1.2
    axis = Axis(payload_arm=r, gravity=Gravity(angle0=math.radians(angle_deg), arm_mass=m_arm,
                                                arm_com=r_com))
    p = PlantParams(payload_kg=m_pay, axis=axis)
    x = jnp.asarray(0.0)  # q(0) = 0: the elevation is angle0
    q, dq, _ = kinematics(x, p)
    torque = -G * (m_arm * r_com + m_pay * r) * math.cos(math.radians(angle_deg))
    got = float(gravity_force(q, dq, p))
    assert got == pytest.approx(torque * float(dq), rel=1e-12, abs=1e-9)
    if angle_deg == 0.0:
        assert got == pytest.approx(-G * (60 * 0.7 + 20 * 1.2) * float(dq), rel=1e-12)
    if angle_deg == 90.0:
        assert abs(got) < 1e-9
    # the arm alone (the controller's known part)
    arm = float(gravity_force(q, dq, p, payload=False))
    assert arm == pytest.approx(-G * m_arm * r_com * math.cos(math.radians(angle_deg))
                                * float(dq), rel=1e-12, abs=1e-9)


def test_gravity_is_minus_the_gradient_of_the_potential_energy():
    axis = Axis(gravity=Gravity(angle0=math.radians(-35.0), arm_mass=80.0, arm_com=0.6,
                                sense=-1.0))
    p = PlantParams(payload_kg=30.0, axis=axis)

    def energy(x):
        q = swing_arm_angle(x, p)
        elev = axis.gravity.angle0 - q
        return G * (80.0 * 0.6 + 30.0 * axis.lever) * jnp.sin(elev)

    for x in (0.02, 0.14, 0.25):
        q, dq, _ = kinematics(jnp.asarray(x), p)
        assert float(gravity_force(q, dq, p)) == pytest.approx(-float(jax.grad(energy)(x)),
                                                               rel=1e-12)


def test_vertical_linear_axis_weighs_m_g():
    axis = Axis(kind="linear", gravity=Gravity(angle0=math.pi / 2))
    p = PlantParams(J0=300.0, payload_kg=25.0, Fc=0.0, Fs=0.0, b_v=0.0, axis=axis)
    cfg = plant.PlantConfig(valve_order=0)
    # chamber forces balanced: the load falls at g
    s = plant.initial_state(p, x0=0.1)
    acc = float(plant.derivative(s, 0.0, p, cfg)[1])
    assert acc == pytest.approx(-G, rel=1e-12)
    # p1 A1 - p2 A2 = m g: it holds
    p1 = 1.5e6
    p2 = (p1 * p.A1 - 325.0 * G) / p.A2
    s = jnp.array([0.1, 0.0, p1, p2, 0.0, 0.0])
    assert abs(float(plant.derivative(s, 0.0, p, cfg)[1])) < 1e-12


def test_plant_files_round_trip_every_kind(tmp_path):
    axes = [Axis(kind="linear", gravity=Gravity(angle0=math.pi / 2)), _table_axis()[0],
            Axis(payload_arm=1.3, gravity=Gravity(angle0=0.2, arm_mass=50, arm_com=0.5))]
    for i, axis in enumerate(axes):
        p = PlantParams(axis=axis)
        io.save_params(tmp_path / f"p{i}.json", p)
        back = io.load_params(tmp_path / f"p{i}.json")
        assert back.axis.kind == axis.kind and back.axis.payload_arm == axis.payload_arm
        assert np.allclose(back.axis.table_q, axis.table_q) and len(back.axis.table_x) == len(
            axis.table_x)
        if axis.gravity is not None:
            assert back.axis.gravity.angle0 == pytest.approx(axis.gravity.angle0, rel=1e-15)
            assert back.axis.gravity.arm_mass == axis.gravity.arm_mass


def test_a_file_without_geometry_is_the_paper_arm_and_default_document_is_unchanged():
    p = io.load_params()
    assert p.axis == Axis() and p == PlantParams()
    doc = io.params_document(PlantParams())
    assert "geometry" not in doc and "gravity" not in doc
    assert list(doc["params"]) == [f for f in PlantParams._fields if f != "axis"]


def test_linear_file_needs_no_triangle_and_bad_blocks_name_the_field(tmp_path):
    vals = {k: v for k, v in io.params_document(PlantParams())["params"].items()
            if k not in ("a", "b", "L0")}
    f = tmp_path / "lin.json"
    f.write_text(json.dumps({"geometry": {"kind": "linear", "_doc": "help"}, "params": vals}))
    assert io.load_params(f).axis.kind == "linear"
    bad = [({"kind": "spiral"}, "geometry.kind"), ({"kind": "linear", "x": [1]}, "geometry.x"),
           ({"kind": "table", "x": [0, 0.1, 0.2], "q": [0, 0.1]}, "geometry.q"),
           ({"kind": "table", "x": [0.0, 0.1, 0.2], "q": [0, 0.1, 0.2]}, "geometry.x")]
    for geo, field in bad:
        f.write_text(json.dumps({"geometry": geo, "params": vals}))
        with pytest.raises(InputError) as e:
            io.load_params(f)
        assert e.value.field == field, (geo, e.value)
    # a lever curve whose slope vanishes inside the stroke
    f.write_text(json.dumps({"geometry": {"kind": "table", "x": [-0.01, 0.1, 0.2, 0.3],
                                          "q": [0.0, 0.1, 0.1, 0.0]}, "params": vals}))
    with pytest.raises(InputError, match="slope"):
        io.load_params(f)
    f.write_text(json.dumps({"gravity": {"arm_mass_kg": 3}, "params": vals}))
    with pytest.raises(InputError) as e:
        io.load_params(f)
    assert e.value.field == "gravity.angle0_deg"


def test_plant_params_jit_when_jax_is_imported_after_the_params():
    """Axis is registered with JAX whichever is imported first (a fresh interpreter)."""
    import subprocess
    import sys

    code = ("from hydroarc_jax.params import PlantParams\nimport jax\n"
            "print(float(jax.jit(lambda p: p.J0 * 2)(PlantParams())))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "157.38", out.stderr[-500:]
