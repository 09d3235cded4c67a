"""Static stage: flow gains and friction from the steady windows (spec section 5).

In a steady window the chambers are in balance (p1' = p2' = 0, leakage neglected), so

    A1 v = kq1 xv s(dP1),     A2 v = kq2 xv s(dP2)                      (flow maps)
    p1 A1 - p2 A2 = F_f(v) + (J0 + J1) q'(x) q''(x) v^2 - f_dist        (force balance)

with dP1 = Ps - p1 extending (xv >= 0), p1 - Pr retracting, and dP2 the other way round. The
inertial term is the swing arm's velocity-squared force (zero only for a linear axis): at
0.25 m/s it is a few hundred newtons, as large as the friction itself, so it is computed from
the known geometry and payload, not neglected. The spool position ``xv`` is the logged command
through the nominal valve lag; inside a steady window that is the mean command, but the
closed loop's command is noisy, and using ``xv`` sample by sample keeps the valve-law branch
(the sign of xv) right at the slowest speeds. Everything here is small numpy least squares.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from hydroarc_jax.geometry import gravity_force, kinematics
from hydroarc_jax.params import PlantParams
from hydroarc_jax.plant import PlantConfig

from .excitation import speed_levels
from .windows import SteadyWindow, line_fit, local_slope


def smooth_signed_sqrt(dp, width):
    """numpy twin of hydroarc_jax.numerics.smooth_signed_sqrt (the plant's orifice law)."""
    return dp / (dp * dp + width * width) ** 0.25


def valve_state(u, Ts, params: PlantParams, config: PlantConfig = PlantConfig()):
    """Spool position (V) from the command, through the nominal valve dynamics.

    First order: exact zero-order-hold recursion, starting at rest on the first command.
    Second order is approximated by its first-order part here (the static stage only needs
    the window means); the dynamic stage simulates the valve exactly.
    """
    u = np.clip(u, -params.u_max, params.u_max)
    if config.valve_order == 0:
        return u.copy()
    a = np.exp(-2.0 * np.pi * params.valve_hz * Ts)
    xv = np.empty_like(u)
    s = u[0]
    for k in range(u.shape[0]):
        xv[k] = s
        s = a * s + (1.0 - a) * u[k]
    return xv


@jax.jit
def _kinematics_grid(x, params: PlantParams):
    q, dq, d2q = jax.vmap(lambda xx: kinematics(xx, params))(x)
    return dq, d2q, gravity_force(q, dq, params)


def _inertial_force(x, v, params: PlantParams):
    """((J0 + J1) q' q'' v^2 - F_g, the effective mass (J0 + J1) q'^2) at positions ``x``:
    the force the chambers spend besides friction at steady speed, the gravity load F_g of
    an axis with a gravity block included (the known geometry and payload, as the inertia).

    q' and q'' come from autodiff of the geometry on a fixed grid over the stroke (one
    compilation for every window) and are interpolated; they are smooth, so 10001 points give
    errors far below the force resolution.
    """
    grid = np.linspace(-0.01, params.stroke + 0.01, 10001)
    dq, d2q, fg = (np.asarray(a) for a in _kinematics_grid(jnp.asarray(grid), params))
    dq_x, d2q_x = np.interp(x, grid, dq), np.interp(x, grid, d2q)
    J = params.J0 + params.J1
    return J * dq_x * d2q_x * v * v - np.interp(x, grid, fg), J * dq_x * dq_x


@dataclass
class WindowData:
    """What the static stage extracts from one steady window."""

    window: SteadyWindow
    log_name: str
    v: float
    x_mean: float
    p1: float
    p2: float
    u: float  # mean command
    r1: float  # mean of xv s(dP1): A1 v + q_c1 = kq1 r1
    r2: float  # mean of xv s(dP2): A2 v + q_c2 = kq2 r2
    q_c1: float  # compressibility flows of the pressure drift, m^3/s
    q_c2: float
    s1: float  # mean of s(dP1) (for the valve offset)
    s2: float
    force: float  # friction force from the force balance, N
    force_se: float


def window_data(logs, windows, params: PlantParams, contexts,
                config: PlantConfig = PlantConfig(), smooth_s: float = 0.2) -> list[WindowData]:
    xv_logs = [valve_state(lg.u, lg.Ts, params, config) for lg in logs]
    out = []
    for w in windows:
        lg, ctx = logs[w.log_index], contexts[w.log_index]
        sl = slice(w.i0, w.i1)
        p1, p2, xv, x = lg.p1[sl], lg.p2[sl], xv_logs[w.log_index][sl] + params.valve_offset, lg.x[sl]
        Ps, Pr = ctx["Ps"], ctx["Pr"]
        s = lambda dp: smooth_signed_sqrt(dp, params.dp_laminar)
        pos = xv >= 0
        s1 = np.where(pos, s(Ps - p1), s(p1 - Pr))
        s2 = np.where(pos, s(p2 - Pr), s(Ps - p2))
        pp = params._replace(payload_kg=ctx["payload_kg"])
        f_in, m_eff = _inertial_force(x, w.v, pp)
        # Residual acceleration: the loop never holds the speed exactly (a limit cycle of a few
        # Hz, a slow drift). Its mean over the window is the change of the smoothed velocity
        # across it (the smoothing commutes with d/dt), times the mean effective mass.
        vs = local_slope(lg.x, lg.Ts, int(round(smooth_s / lg.Ts)))
        acc = (vs[w.i1 - 1] - vs[w.i0]) / (lg.t[w.i1 - 1] - lg.t[w.i0])
        f = p1 * params.A1 - p2 * params.A2 - f_in + params.f_dist - float(np.mean(m_eff)) * acc
        # Slow pressure drift (the chambers' pressure level settles slowly at low speed, as the
        # valve openings that set it are small): part of the flow compresses the oil instead of
        # moving the rod. Corrected with the initial beta_e, d(p)/dt from a line fit.
        dp1 = line_fit(lg.t[sl], p1)[0]
        dp2 = line_fit(lg.t[sl], p2)[0]
        V1 = params.Vh1 + params.A1 * float(x.mean())
        V2 = params.Vh2 - params.A2 * float(x.mean())
        q_c1 = V1 / params.beta_e * dp1  # = Q1 - A1 v
        q_c2 = -V2 / params.beta_e * dp2  # = Q2 - A2 v
        # Standard error of the mean force from 50 ms block means: the closed loop makes the
        # force fluctuations correlated over tens of ms, so the per-sample std would flatter.
        nb = max(2, f.shape[0] // max(1, int(round(0.05 / lg.Ts))))
        blocks = np.array([b.mean() for b in np.array_split(f, nb)])
        out.append(WindowData(
            window=w, log_name=lg.name, v=w.v, x_mean=float(x.mean()), p1=float(p1.mean()),
            p2=float(p2.mean()), u=float(lg.u[sl].mean()), r1=float(np.mean(xv * s1)),
            r2=float(np.mean(xv * s2)), q_c1=q_c1, q_c2=q_c2, s1=float(s1.mean()), s2=float(s2.mean()),
            force=float(f.mean()), force_se=float(blocks.std(ddof=1) / np.sqrt(nb)),
        ))
    return out


def _wls_gain(y, r, sig):
    """Weighted least squares y = k r: (k, standard error scaled by the residual variance)."""
    w = 1.0 / sig**2
    k = float(np.sum(w * y * r) / np.sum(w * r * r))
    res = (y - k * r) / sig
    dof = max(1, y.shape[0] - 1)
    s2 = float(np.sum(res * res) / dof)
    return k, float(np.sqrt(s2 / np.sum(w * r * r))), float(np.sum(res * res))


@dataclass
class FlowFit:
    kq1: float
    kq2: float
    kq1_se: float
    kq2_se: float
    valve_offset: float = 0.0
    per_direction: dict = field(default_factory=dict)  # kq1_ext, kq1_ret, ... and their se


def fit_flow(data: list[WindowData], params: PlantParams, per_direction: bool = True,
             rel_floor: float = 0.003) -> FlowFit:
    """kq1, kq2 from A1 v = kq1 r1, A2 v = kq2 r2 over all windows (both directions).

    Each point is weighted by its velocity uncertainty plus a relative floor ``rel_floor``
    (unmodelled window-to-window variation), and the standard errors are scaled by the
    residual variance, so they reflect the scatter actually seen.
    """
    v = np.array([d.v for d in data])
    vse = np.array([d.window.v_se for d in data])
    sig_v = np.sqrt(vse**2 + (rel_floor * v) ** 2)
    r1, r2 = np.array([d.r1 for d in data]), np.array([d.r2 for d in data])
    y1 = params.A1 * v + np.array([d.q_c1 for d in data])
    y2 = params.A2 * v + np.array([d.q_c2 for d in data])
    kq1, kq1_se, _ = _wls_gain(y1, r1, params.A1 * sig_v)
    kq2, kq2_se, _ = _wls_gain(y2, r2, params.A2 * sig_v)
    fit = FlowFit(kq1, kq2, kq1_se, kq2_se)
    if per_direction:
        for name, sel in (("ext", v > 0), ("ret", v < 0)):
            if np.count_nonzero(sel) >= 2:
                k1, e1, _ = _wls_gain(y1[sel], r1[sel], params.A1 * sig_v[sel])
                k2, e2, _ = _wls_gain(y2[sel], r2[sel], params.A2 * sig_v[sel])
                fit.per_direction.update({f"kq1_{name}": k1, f"kq1_{name}_se": e1,
                                          f"kq2_{name}": k2, f"kq2_{name}_se": e2})
    return fit


def fit_flow_with_offset(logs, windows, params, contexts, config=PlantConfig(),
                         bound: float = 0.5) -> FlowFit:
    """kq1, kq2 and a valve null offset (V): golden-section search over the offset, with the
    gains by least squares at each trial (the regressors are recomputed with the shifted
    spool, so the valve-law branch stays right)."""
    def sse(off):
        d = window_data(logs, windows, params._replace(valve_offset=off), contexts, config)
        v = np.array([w.v for w in d])
        sig = np.sqrt(np.array([w.window.v_se for w in d]) ** 2 + (0.003 * v) ** 2)
        y1 = params.A1 * v + np.array([w.q_c1 for w in d])
        y2 = params.A2 * v + np.array([w.q_c2 for w in d])
        a = _wls_gain(y1, np.array([w.r1 for w in d]), params.A1 * sig)[2]
        b = _wls_gain(y2, np.array([w.r2 for w in d]), params.A2 * sig)[2]
        return a + b

    lo, hi = -bound, bound
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, e = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fe = sse(c), sse(e)
    for _ in range(40):
        if fc < fe:
            hi, e, fe = e, c, fc
            c = hi - g * (hi - lo)
            fc = sse(c)
        else:
            lo, c, fc = c, e, fe
            e = lo + g * (hi - lo)
            fe = sse(e)
    off = 0.5 * (lo + hi)
    fit = fit_flow(window_data(logs, windows, params._replace(valve_offset=off), contexts, config), params)
    fit.valve_offset = off
    return fit


def friction_model(v, Fc, Fs, vs, b_v, eps_v=1e-4):
    """Spec 1.2, numpy: [Fc + (Fs - Fc) exp(-(v/vs)^2)] tanh(v/eps_v) + b_v v."""
    return (Fc + (Fs - Fc) * np.exp(-((v / vs) ** 2))) * np.tanh(v / eps_v) + b_v * v


@dataclass
class FrictionFit:
    Fc: float
    Fs: float
    vs: float
    b_v: float
    std_errors: dict
    stribeck_identified: bool  # False: Fs, vs kept at their initial values
    rms_residual: float
    held: dict = field(default_factory=dict)  # {name: why} terms kept at the initial values


def fit_friction(v, F, F_se, params: PlantParams, min_stribeck_weight: float = 0.1) -> FrictionFit:
    """Stribeck + viscous curve through the friction points of both directions.

    For a fixed Stribeck velocity ``vs`` the model is linear in (Fc, Fs, b_v), so ``vs`` is
    profiled over a log grid and refined by golden section. If no point is slow enough to
    feel the Stribeck term (its weight exp(-(v/vs)^2) below ``min_stribeck_weight`` at every
    point), Fs and vs cannot be told apart from Fc: they keep their initial values (the
    dynamic stage may still refine them) and only Fc, b_v are fitted.
    """
    v, F = np.asarray(v, float), np.asarray(F, float)
    sig = np.sqrt(np.asarray(F_se, float) ** 2 + 1.0)  # 1 N floor keeps the weights finite
    sgn = np.tanh(v / params.eps_v)

    def design(vs_):
        e = np.exp(-((v / vs_) ** 2))
        return np.stack([(1.0 - e) * sgn, e * sgn, v], axis=1)

    def solve(vs_):
        X = design(vs_) / sig[:, None]
        coef, *_ = np.linalg.lstsq(X, F / sig, rcond=None)
        r = F / sig - X @ coef
        return coef, float(r @ r)

    vs_stat = None
    if v.size >= 4:
        grid = np.geomspace(1e-3, 0.2, 200)
        sse = np.array([solve(g)[1] for g in grid])
        i = int(np.argmin(sse))
        lo, hi = grid[max(0, i - 1)], grid[min(grid.size - 1, i + 1)]
        gr = (np.sqrt(5.0) - 1.0) / 2.0
        for _ in range(50):
            c, d = hi - gr * (hi - lo), lo + gr * (hi - lo)
            if solve(c)[1] < solve(d)[1]:
                hi = d
            else:
                lo = c
        vs_stat = 0.5 * (lo + hi)
        weight = np.max(np.exp(-((v / vs_stat) ** 2)))
        coef, _ = solve(vs_stat)
        if weight >= min_stribeck_weight and coef[1] >= 0 and coef[0] >= 0 and 1e-3 < vs_stat < 0.2:
            Fc, Fs, b_v = (float(c) for c in coef)
            J = _friction_jacobian(v, Fc, Fs, vs_stat, b_v, params.eps_v) / sig[:, None]
            r = (F - friction_model(v, Fc, Fs, vs_stat, b_v, params.eps_v)) / sig
            return _finish(J, r, dict(Fc=Fc, Fs=Fs, vs=vs_stat, b_v=b_v), True)
    # Fc, b_v only, with the Stribeck part of the initial parameters subtracted.
    e = np.exp(-((v / params.vs) ** 2))
    y = F - params.Fs * e * sgn
    if len(speed_levels(v)) < 2:
        # One speed (in one or both directions): Coulomb and viscous friction add up to one
        # number there; b_v is held at the plant file's value and Fc takes the rest.
        X = ((1.0 - e) * sgn)[:, None]
        coef, *_ = np.linalg.lstsq(X / sig[:, None], (y - params.b_v * v) / sig, rcond=None)
        r = (y - params.b_v * v - X @ coef) / sig
        res = _finish(X / sig[:, None], r, dict(Fc=float(coef[0])), False)
        res.b_v = float(params.b_v)
        res.held["b_v"] = (f"the steady windows are at one speed ({abs(v[0]):.3g} m/s): "
                           "viscous and Coulomb friction need two or more speeds")
    else:
        X = np.stack([(1.0 - e) * sgn, v], axis=1)
        coef, *_ = np.linalg.lstsq(X / sig[:, None], y / sig, rcond=None)
        Fc, b_v = float(coef[0]), float(coef[1])
        r = (y - X @ coef) / sig
        res = _finish(X / sig[:, None], r, dict(Fc=Fc, b_v=b_v), False)
    res.Fs, res.vs = float(params.Fs), float(params.vs)
    for n in ("Fs", "vs"):
        res.held[n] = "no steady window slow enough to feel the Stribeck term"
    return res


def _friction_jacobian(v, Fc, Fs, vs, b_v, eps_v):
    e = np.exp(-((v / vs) ** 2))
    sgn = np.tanh(v / eps_v)
    d_vs = (Fs - Fc) * e * 2.0 * v * v / vs**3 * sgn
    return np.stack([(1.0 - e) * sgn, e * sgn, d_vs, v], axis=1)


def _finish(J, r, values, stribeck) -> FrictionFit:
    """The fit record; a standard error only where the points over-determine the fit (with
    as many points as terms the residuals are zero and say nothing about the scatter)."""
    names = list(values)
    dof = r.size - len(names)
    se = {}
    if dof >= 1:
        s2 = float(r @ r) / dof
        try:
            cov = np.linalg.inv(J.T @ J) * s2
            se = {n: float(np.sqrt(max(cov[i, i], 0.0))) for i, n in enumerate(names)}
        except np.linalg.LinAlgError:
            se = {}
    vals = dict(Fc=np.nan, Fs=np.nan, vs=np.nan, b_v=np.nan)
    vals.update(values)
    return FrictionFit(vals["Fc"], vals["Fs"], vals["vs"], vals["b_v"], se, stribeck,
                       float(np.sqrt(np.mean(r * r))))


@dataclass
class StaticResult:
    data: list  # WindowData per window
    flow: FlowFit
    friction: FrictionFit
    params: PlantParams  # the initial params with the static estimates put in
    std_errors: dict
    warnings: list


def static_stage(logs, windows, params: PlantParams, contexts, config=PlantConfig(),
                 fit_offset: bool = False, per_direction: bool = True) -> StaticResult:
    """Flow gains, then the friction curve, from the steady windows of all logs."""
    warnings = []
    if fit_offset:
        flow = fit_flow_with_offset(logs, windows, params, contexts, config)
        params = params._replace(valve_offset=flow.valve_offset)
    data = window_data(logs, windows, params, contexts, config)
    if not fit_offset:
        flow = fit_flow(data, params, per_direction)
    dirs = {np.sign(d.v) for d in data}
    if len(dirs) < 2:
        warnings.append("steady windows in one direction only: kq1 and kq2 each rest on one "
                        "valve-law branch, and the friction curve on one side")
    fr = fit_friction([d.v for d in data], [d.force for d in data], [d.force_se for d in data], params)
    if not fr.stribeck_identified:
        warnings.append("static stage: no steady window slow enough to resolve the Stribeck "
                        f"term; Fs and vs kept at {params.Fs:g} N and {params.vs:g} m/s for now")
    if not fr.std_errors:
        warnings.append(f"static stage: {len(data)} friction point(s) for {4 - len(fr.held)} "
                        "term(s): no standard errors (nothing over-determines them)")
    se = {"kq1": flow.kq1_se, "kq2": flow.kq2_se, **fr.std_errors}
    new = params._replace(kq1=flow.kq1, kq2=flow.kq2, Fc=max(fr.Fc, 0.0), Fs=max(fr.Fs, 0.0),
                          vs=fr.vs, b_v=max(fr.b_v, 0.0))
    return StaticResult(data, flow, fr, new, se, warnings)
