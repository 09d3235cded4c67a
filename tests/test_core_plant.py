"""The truth plant against closed forms, the paper's Fig. 2 numbers and scipy's solve_ivp."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from hydroarc_jax import PlantConfig, PlantParams, plant
from hydroarc_jax.geometry import effective_mass, kinematics


@pytest.mark.parametrize("payload_kg, lo, hi", [(0.0, 2030.0, 6656.0), (45.0, 5745.0, 18836.0)])
def test_effective_mass_span_matches_paper_fig2(payload_kg, lo, hi):
    p = PlantParams(payload_kg=payload_kg)
    xs = jnp.linspace(0.0, p.stroke, 4001)
    m = jax.vmap(lambda x: effective_mass(x, p))(xs)
    assert float(m.min()) == pytest.approx(lo, rel=5e-3)
    assert float(m.max()) == pytest.approx(hi, rel=5e-3)


def test_geometry_derivatives_by_autodiff_match_finite_differences():
    p = PlantParams()
    for x in (0.01, 0.14, 0.27):
        q = lambda xx: kinematics(jnp.asarray(xx), p)[0]
        _, dq, d2q = kinematics(jnp.asarray(x), p)
        h = 1e-5
        assert float(dq) == pytest.approx(float((q(x + h) - q(x - h)) / (2 * h)), rel=1e-7)
        assert float(d2q) == pytest.approx(
            float((q(x + h) - 2 * q(x) + q(x - h)) / h**2), rel=1e-4)


def test_user_geometry_is_used_by_the_plant():
    """A linear linkage q = x / r gives the constant mass (J0 + J1) / r^2."""
    r = 0.05
    cfg = PlantConfig(geometry=lambda x, p: x / r)
    p = PlantParams(Fc=0.0, Fs=0.0, b_v=0.0)
    s = plant.initial_state(p, x0=0.1, p1_0=2e6).at[plant.P2].set(0.0)
    acc = plant.derivative(s, 0.0, p, cfg)[plant.V]
    assert float(acc) == pytest.approx(2e6 * p.A1 / (p.J0 / r**2), rel=1e-12)


def _command_sequence():
    """A fixed 2 s valve-command sequence, piecewise constant over 0.1 s (volts)."""
    # Steps small enough that neither chamber cavitates: the floor is a discontinuity that
    # an adaptive reference integrator cannot step through (it is tested separately).
    # (A 20 kg arm decelerated from 0.14 m/s by a 1 V step already cavitates chamber 1.)
    return np.array([0.5, 1.0, 1.5, 1.0, 0.5, 0.0, -0.5, -1.0, -1.5, -1.0,
                     -0.5, 0.0, 0.5, 1.0, 0.5, 0.0, -0.5, 0.0, 0.5, 0.0])


def test_rk4_rollout_matches_solve_ivp():
    """RK4 (4 sub-steps per 1 ms) against an adaptive DOP853 solution at rtol 1e-10.

    Measured (jax 0.10.2, float64): max |dx| = 9.1e-9 m, |dv| = 2.5e-7 m/s, |dp1| = 5.8 Pa,
    |dp2| = 3.6 Pa over the 2 s run; the assertions leave a factor of about 3 above that.
    """
    p = PlantParams(payload_kg=0.0)
    cfg = PlantConfig(valve_order=1, n_substeps=4)
    s0 = plant.initial_state(p, x0=0.10)
    Ts = 1e-3
    per_segment = 100
    cmds = _command_sequence()
    u_seq = jnp.repeat(jnp.asarray(cmds), per_segment)
    step = lambda s, u: (plant.step(s, u, Ts, p, cfg),) * 2
    _, traj = jax.jit(lambda s0, us: jax.lax.scan(step, s0, us))(s0, u_seq)
    traj = np.asarray(traj)

    rhs = jax.jit(lambda s, u: plant.derivative(s, u, p, cfg))
    y = np.asarray(s0)
    ref = []
    for k, u in enumerate(cmds):
        t0, t1 = k * per_segment * Ts, (k + 1) * per_segment * Ts
        t_eval = np.minimum(t0 + Ts * np.arange(1, per_segment + 1), t1)
        sol = solve_ivp(lambda t, yy: np.asarray(rhs(jnp.asarray(yy), u)), (t0, t1), y,
                        method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
        assert sol.success
        ref.append(sol.y.T)
        y = sol.y[:, -1]
    ref = np.concatenate(ref)
    assert np.all(ref[:, plant.P1] > 0) and np.all(ref[:, plant.P2] > 0)  # floor not active
    assert np.max(np.abs(traj[:, plant.X] - ref[:, plant.X])) < 3e-8
    assert np.max(np.abs(traj[:, plant.V] - ref[:, plant.V])) < 1e-6
    assert np.max(np.abs(traj[:, plant.P1] - ref[:, plant.P1])) < 20.0
    assert np.max(np.abs(traj[:, plant.P2] - ref[:, plant.P2])) < 20.0
    # and the motion is real: the arm travels and both chambers swing
    assert np.ptp(ref[:, plant.X]) > 0.01 and np.ptp(ref[:, plant.P1]) > 5e5


def test_constant_command_settles_near_0p1_m_per_s_extending():
    """Spec 1.4: steady extension at 0.1 m/s needs about 2.3 V."""
    p = PlantParams()
    s = plant.initial_state(p, x0=0.02)
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: (plant.step(c, 2.32, 1e-3, p), c[plant.V]),
                                         s, None, length=1500))
    s_end, v = run(s)
    v = np.asarray(v)
    assert v[-1] == pytest.approx(0.1, rel=0.05)
    assert abs(v[-1] - v[-300]) < 2e-3  # settled: the last 0.3 s is steady


def test_cavitation_floor_keeps_pressures_nonnegative():
    p = PlantParams()
    # Extending at 0.2 m/s with the valve closed: chamber 1 grows with no inflow.
    s = plant.initial_state(p, x0=0.10, v0=0.2, p1_0=2e5)
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: (plant.step(c, 0.0, 1e-3, p),) * 2,
                                         s, None, length=300))
    _, traj = run(s)
    traj = np.asarray(traj)
    assert traj[:, plant.P1].min() >= 0.0
    assert traj[:, plant.P1].min() < 1e3  # the floor was reached, not just approached


def test_end_stop_holds_the_rod_inside_the_stroke():
    p = PlantParams()
    s = plant.initial_state(p, x0=0.25)
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: (plant.step(c, 10.0, 1e-3, p),) * 2,
                                         s, None, length=1000))
    _, traj = run(s)
    x = np.asarray(traj)[:, plant.X]
    # 1e8 N/m against ~6600 kg hit at ~0.4 m/s: v sqrt(m/k) ~ 3 mm of penetration at most
    assert x.max() < p.stroke + 3e-3 and x[-1] > p.stroke - 1e-3


def test_second_order_valve_tracks_its_command():
    p = PlantParams()
    cfg = PlantConfig(valve_order=2)
    s = plant.initial_state(p, x0=0.1)
    run = jax.jit(lambda s: jax.lax.scan(lambda c, _: (plant.step(c, 1.0, 1e-3, p, cfg),) * 2,
                                         s, None, length=300))
    _, traj = run(s)
    xv = np.asarray(traj)[:, plant.XV]
    assert xv[-1] == pytest.approx(1.0, abs=1e-3) and xv.max() < 1.1  # zeta 0.7: < 5 % overshoot
