"""Pieces of the identification against references: steady windows against the run plan,
the static least squares on exact data, the valve and inertial terms against the core plant,
the segment simulation against the core plant rollout, the Gauss-Newton blocks against finite
differences, the Schur-complement LM step against the dense solve, the covariance against the
textbook linear least-squares formula."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import jsonfiles, plant, plant_files
from hydroarc_jax.geometry import kinematics
from hydroarc_jax.plant import PlantConfig
from identification import dynamic_fit as dfit
from identification import uncertainty as unc
from identification.logs import Log, load_logs
from identification.segments import make_segments, noise_std
from identification.static_fit import (
    WindowData, _inertial_force, fit_flow, fit_friction, friction_model, valve_state,
)
from hydroarc.synth_logs import plan_runs
from identification.windows import SteadyWindow, find_windows, local_slope


@pytest.fixture(scope="module")
def bundled():
    return load_logs([jsonfiles.data_path("logs")])


def test_steady_windows_of_the_bundled_logs_lie_in_the_hold_phase(bundled):
    plans = {r.name: r for r in plan_runs()}
    for i, lg in enumerate(bundled):
        wins = find_windows(lg, i)
        assert len(wins) == 1, lg.name
        w, r = wins[0], plans[lg.name]
        assert w.v == pytest.approx(np.sign(r.x_end - r.x_start) * r.speed, rel=0.02)
        hold0 = r.t_start + r.speed / r.accel
        hold1 = hold0 + (abs(r.x_end - r.x_start) - r.speed**2 / r.accel) / r.speed
        assert lg.t[w.i0] >= hold0 and lg.t[w.i1 - 1] <= hold1, lg.name
        assert w.n * lg.Ts >= 0.25


def test_windows_split_a_run_holding_two_speeds():
    Ts, n = 1e-3, 4000
    t = np.arange(n) * Ts
    v = np.where(t < 0.5, 0.0, np.where(t < 2.0, 0.05, 0.12))
    x = 0.03 + np.cumsum(v) * Ts + 3e-4 * np.random.default_rng(0).standard_normal(n)
    lg = Log("two.csv", t, x, np.full(n, 1e6), np.full(n, 2e6), np.where(v > 0, 1.0, 0.0))
    wins = find_windows(lg)
    assert [round(w.v, 2) for w in wins] == [0.05, 0.12]
    assert all(abs(w.v_se) < 1e-3 for w in wins)


def test_local_slope_of_a_line_is_exact():
    t = np.arange(500) * 1e-3
    s = local_slope(0.3 + 0.07 * t, 1e-3, 51)
    np.testing.assert_allclose(s[25:-25], 0.07, rtol=1e-10)
    assert np.isnan(s[:25]).all()


def _window(v, r1, r2):
    w = SteadyWindow(0, 0, 1000, v, 1e-5)
    return WindowData(w, "x", v, 0.1, 1e6, 2e6, 1.0, r1, r2, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0)


def test_flow_gains_are_exact_on_exact_windows():
    p = plant_files.load_params()
    kq1, kq2 = 3.7e-8, 3.5e-8
    data = []
    for v in (0.01, 0.05, 0.2, -0.02, -0.1):
        r1, r2 = p.A1 * v / kq1, p.A2 * v / kq2
        data.append(_window(v, r1, r2))
    fit = fit_flow(data, p)
    assert fit.kq1 == pytest.approx(kq1, rel=1e-12)
    assert fit.kq2 == pytest.approx(kq2, rel=1e-12)
    assert fit.per_direction["kq1_ret"] == pytest.approx(kq1, rel=1e-12)


def test_friction_curve_is_recovered_from_exact_points():
    p = plant_files.load_params()
    truth = dict(Fc=240.0, Fs=330.0, vs=0.012, b_v=1300.0)
    v = np.array([0.005, 0.01, 0.02, 0.05, 0.1, 0.25])
    v = np.concatenate([v, -v])
    F = friction_model(v, **truth)
    fr = fit_friction(v, F, np.ones_like(v), p)
    assert fr.stribeck_identified
    for k, val in truth.items():
        assert getattr(fr, k) == pytest.approx(val, rel=1e-6), k


def test_friction_without_slow_points_holds_the_stribeck_part():
    p = plant_files.load_params()
    v = np.array([0.08, 0.15, 0.25, -0.08, -0.15, -0.25])
    F = friction_model(v, 240.0, p.Fs, p.vs, 1300.0)
    fr = fit_friction(v, F, np.ones_like(v), p)
    assert not fr.stribeck_identified
    assert (fr.Fs, fr.vs) == (p.Fs, p.vs)
    assert fr.Fc == pytest.approx(240.0, rel=1e-9) and fr.b_v == pytest.approx(1300.0, rel=1e-9)


def test_inertial_force_matches_autodiff_kinematics():
    p = plant_files.load_params()._replace(payload_kg=20.0)
    x = np.linspace(0.0, p.stroke, 37)
    f, m = _inertial_force(x, 0.2, p)
    for xi, fi, mi in zip(x, f, m):
        _, dq, d2q = kinematics(jnp.asarray(xi), p)
        J = p.J0 + p.J1
        assert fi == pytest.approx(float(J * dq * d2q * 0.04), rel=1e-6)
        assert mi == pytest.approx(float(J * dq * dq), rel=1e-6)


def test_valve_state_matches_the_plant_spool():
    p = plant_files.load_params()
    u = np.concatenate([np.zeros(50), np.full(200, 2.0), np.linspace(2, -3, 250)])
    xv_est = valve_state(u, 1e-3, p)

    def body(s, uk):
        return plant.step(s, uk, 1e-3, p), s[plant.XV]

    _, xv = jax.lax.scan(body, plant.initial_state(p), jnp.asarray(u))
    np.testing.assert_allclose(xv_est, np.asarray(xv), atol=1e-9)


# -- dynamic stage pieces (one small problem, compiled once) ---------------------------------

@pytest.fixture(scope="module")
def small():
    """Two open-loop logs of the truth plant; a small fit problem on them."""
    truth = plant_files.load_params()._replace(beta_e=2.3e8, Fc=240.0, payload_kg=10.0)
    n = 700
    rng = np.random.default_rng(3)
    logs = []
    for sgn in (1.0, -1.0):
        u = np.concatenate([np.full(300, 0.3 * sgn),
                            sgn * (1.0 + 0.5 * np.sin(np.arange(n - 300) * 0.02))
                            + 0.2 * rng.standard_normal(n - 300)])
        x0 = 0.06 if sgn > 0 else 0.22
        s0 = plant.initial_state(truth, x0=x0).at[plant.XV].set(u[0])

        def body(s, uk):
            return plant.step(s, uk, 1e-3, truth), s

        _, states = jax.lax.scan(body, s0, jnp.asarray(u))
        states = np.asarray(states)
        t = np.arange(n) * 1e-3
        logs.append(Log(f"s{sgn:+.0f}.csv", t, states[:, 0], states[:, 2], states[:, 3], u,
                        metadata={"payload_kg": 10.0}))
        logs[-1].states = states
    ctx = [lg.context(truth) for lg in logs]
    segs = make_segments(logs, ctx, length=60, prefix=300)
    # Three segments whose spool warm-up starts inside the constant-command part, where the
    # spool is at rest on the command (then the warm-up reproduces the spool exactly).
    segs = type(segs)(*(a[[0, 2, 6]] for a in segs))
    assert np.all(segs.start - 300 < 300) and np.all(segs.start >= 300)
    names = ("kq1", "beta_e", "Fc", "b_v")
    prob = dfit.FitProblem(names, truth, dfit.initial_values(names, truth), segs,
                           np.array([3e-4, 3e4, 3e4]), 1e-3)
    return truth, logs, prob, dfit.Solver(prob)


def test_segment_simulation_reproduces_the_plant_rollout(small):
    truth, logs, prob, solver = small
    segs = prob.segs
    # Start each segment from the true state: the prediction must be the plant's trajectory
    # (the spool warm-up over the constant-command prefix reproduces the true spool exactly).
    true0 = np.stack([logs[li].states[k, :4] for li, k in zip(segs.log_index, segs.start)])
    deltas = (true0 - segs.state0) / dfit.STATE_SCALE
    pred = solver.predict(np.zeros(len(prob.names)), deltas)
    for s in range(segs.u.shape[0]):
        lg, k0 = logs[segs.log_index[s]], segs.start[s]
        ref = lg.states[k0:k0 + 60][:, [0, 2, 3]]
        np.testing.assert_allclose(pred[s, :, 0], ref[:, 0], atol=1e-10)
        np.testing.assert_allclose(pred[s, :, 1:], ref[:, 1:], atol=1e-3)


def test_gauss_newton_blocks_match_finite_differences(small):
    truth, logs, prob, solver = small
    G, S = len(prob.names), prob.segs.u.shape[0]
    theta = np.array([0.01, -0.05, 0.1, 0.02])
    deltas = np.random.default_rng(1).normal(0, 0.3, (S, 4))
    blk = solver.blocks(theta, deltas)
    r0 = solver.residuals(theta, deltas)
    h = 1e-6
    Jg = np.zeros((S, r0[0].size, G))
    for i in range(G):
        e = np.zeros(G)
        e[i] = h
        Jg[:, :, i] = ((solver.residuals(theta + e, deltas) - solver.residuals(theta - e, deltas))
                       / (2 * h)).reshape(S, -1)
    Jl = np.zeros((S, r0[0].size, 4))
    for k in range(4):
        d = np.zeros((S, 4))
        d[:, k] = h
        Jl[:, :, k] = ((solver.residuals(theta, deltas + d) - solver.residuals(theta, deltas - d))
                       / (2 * h)).reshape(S, -1)
    A = np.einsum("sni,snj->ij", Jg, Jg)
    np.testing.assert_allclose(np.asarray(blk.A), A, rtol=1e-4, atol=1e-6 * np.abs(A).max())
    B = np.einsum("sni,snk->sik", Jg, Jl)
    np.testing.assert_allclose(np.asarray(blk.B), B, rtol=1e-4, atol=1e-6 * np.abs(B).max())
    assert float(blk.cost) == pytest.approx(float(np.sum(r0 * r0)), rel=1e-10)


def test_schur_lm_step_equals_the_dense_solve(small):
    truth, logs, prob, solver = small
    G, S = len(prob.names), prob.segs.u.shape[0]
    theta = np.array([0.02, 0.1, -0.1, 0.05])
    deltas = np.zeros((S, 4))
    blk = solver.blocks(theta, deltas)
    lam = 0.3
    dg, dl, _ = dfit._lm_step(blk, lam, jnp.ones(G, bool))
    # Dense normal equations with the block-arrow structure written out.
    n = G + 4 * S
    H = np.zeros((n, n))
    g = np.zeros(n)
    H[:G, :G] = np.asarray(blk.A)
    g[:G] = np.asarray(blk.a)
    for s in range(S):
        sl = slice(G + 4 * s, G + 4 * s + 4)
        H[:G, sl] = np.asarray(blk.B[s])
        H[sl, :G] = np.asarray(blk.B[s]).T
        H[sl, sl] = np.asarray(blk.C[s])
        g[sl] = np.asarray(blk.c[s])
    Hd = H + lam * np.diag(np.diag(H))
    step = -np.linalg.solve(Hd, g)
    np.testing.assert_allclose(np.asarray(dg), step[:G], rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(np.asarray(dl).ravel(), step[G:], rtol=1e-5, atol=1e-9)


def test_lm_recovers_the_truth_from_exact_data(small):
    truth, logs, prob, solver = small
    # Start 5-10 % off: the fit must come back to the truth (noise-free data).
    start = prob.base._replace(kq1=truth.kq1 * 1.05, beta_e=truth.beta_e * 0.9, Fc=260.0, b_v=900.0)
    p2 = dfit.FitProblem(prob.names, start, dfit.initial_values(prob.names, start), prob.segs,
                         prob.sigma, prob.Ts)
    s2 = dfit.Solver(p2)
    lm = dfit.levenberg_marquardt(s2, np.zeros(4), np.ones(4, bool), max_iter=40, ftol=1e-12)
    vals = dfit.physical_values(lm.theta, p2)
    assert lm.failure is None
    assert vals["kq1"] == pytest.approx(truth.kq1, rel=1e-4)
    assert vals["beta_e"] == pytest.approx(truth.beta_e, rel=1e-3)
    assert vals["b_v"] == pytest.approx(truth.b_v, rel=2e-2)


def test_noise_std_estimate():
    rng = np.random.default_rng(5)
    t = np.arange(20000) * 1e-3
    lg = Log("n.csv", t, 0.1 + 0.05 * np.sin(t) + 3e-4 * rng.standard_normal(t.size),
             1e6 + 1e5 * np.sin(3 * t) + 3e4 * rng.standard_normal(t.size),
             2e6 + 2e4 * rng.standard_normal(t.size), np.zeros(t.size))
    np.testing.assert_allclose(noise_std([lg]), [3e-4, 3e4, 2e4], rtol=0.03)


# -- uncertainty ------------------------------------------------------------------------------

def test_safe_inverse_matches_inverse_and_flags_dead_parameters():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((50, 3)) * np.array([1e3, 1.0, 1e-4])
    info = X.T @ X
    np.testing.assert_allclose(unc.safe_inverse(info), np.linalg.inv(info), rtol=1e-8)
    dead = np.zeros((4, 4))
    dead[:3, :3] = info
    inv = unc.safe_inverse(dead)
    assert np.isinf(inv[3, 3]) and np.all(inv[3, :3] == 0)
    np.testing.assert_allclose(inv[:3, :3], np.linalg.inv(info), rtol=1e-8)


def test_select_identifiable_drops_the_unresolved_parameter():
    X = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 1.0, 1.0 + 1e-4]]) * 100.0
    info = X.T @ X
    kinds = [("log", 1.0)] * 3
    free, dropped = unc.select_identifiable(info, np.ones(3, bool), kinds, np.ones(3), ("a", "b", "c"))
    assert free[0] and list(dropped) and (not free[1] or not free[2])
    assert unc.relative_std(info, free, kinds, np.ones(3))[free].max() <= unc.MAX_REL_STD


def test_gauss_newton_covariance_is_the_linear_least_squares_formula():
    rng = np.random.default_rng(2)
    X = np.column_stack([np.ones(200), np.linspace(0, 1, 200)])
    y = X @ [2.0, 3.0] + 0.1 * rng.standard_normal(200)
    beta, res, *_ = np.linalg.lstsq(X, y, rcond=None)
    cost = float(res[0])
    u = unc.gauss_newton(X.T @ X, np.ones(2, bool), np.ones(2), beta, ("a", "b"), cost, 200, 0)
    ref = cost / (200 - 2) * np.linalg.inv(X.T @ X)
    np.testing.assert_allclose(u.covariance, ref, rtol=1e-10)
    lo, hi = u.intervals()["b"]
    assert lo < 3.0 < hi and hi - lo == pytest.approx(2 * unc.Z95 * np.sqrt(ref[1, 1]))
