"""Numba peer: the truth plant, the sensors and ARC1 as a plain compiled loop.

This is what a Python user who wants speed writes by hand: one ``@njit`` function per
scenario with every derivative derived on paper, and ``prange`` over the scenario batch so
all cores work. It mirrors ``hydroarc_jax`` operation by operation (same RK4 sub-steps, same
smoothed orifice law, same guarded square roots and divisions, same divergence freeze, same
running metrics), so that its trajectories equal the JAX rollout's to rounding error; the
test ``tests/test_peers.py`` checks that, otherwise the timings would mean nothing.

What JAX gets by autodiff is written out here:
- the swing-arm kinematics q'(x), q''(x), q'''(x) of arccos((a^2 + b^2 - L^2) / (2ab));
- alpha2dot_c and d(alpha2)/dx2 of the backstepping design (the JAX controller takes them as
  jvps of alpha2).

Only ARC1 with the first-order truth valve (``PlantConfig()`` defaults: valve_order=1,
4 RK4 sub-steps, the default geometry) is implemented: that is the benchmarked case.
Not part of the package; needs ``numba`` (the ``bench`` extra).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from hydroarc_jax.params import ArcGains, PlantParams, SensorParams
from hydroarc_jax.controllers.nominal import resolve_theta

SC3 = 2.8085e6
SC4 = 0.08588

# Index constants into the flat parameter arrays (numba treats module globals as constants).
_PF = {name: i for i, name in enumerate(PlantParams._fields)}
iA, iB, iL0, iSTROKE, iJ0, iPAY = (_PF[k] for k in ("a", "b", "L0", "stroke", "J0", "payload_kg"))
iA1, iA2, iVH1, iVH2, iBETA, iPS, iPR = (
    _PF[k] for k in ("A1", "A2", "Vh1", "Vh2", "beta_e", "Ps", "Pr"))
iCTM, iCEM1, iCEM2 = (_PF[k] for k in ("Ctm", "Cem1", "Cem2"))
iKQ1, iKQ2, iUMAX, iVHZ, iVOFF, iDPL = (
    _PF[k] for k in ("kq1", "kq2", "u_max", "valve_hz", "valve_offset", "dp_laminar"))
iFC, iFS, iVS, iBV, iEPS, iFDIST, iSTOPK, iSTOPC = (
    _PF[k] for k in ("Fc", "Fs", "vs", "b_v", "eps_v", "f_dist", "stop_k", "stop_c"))
J1_PER_KG = 3.2


def pack_plant(p: PlantParams) -> np.ndarray:
    """The numeric fields at their PlantParams positions (the axis's slot holds NaN: the peer
    models the paper's swing arm without gravity, and refuses another axis)."""
    from hydroarc_jax.params import SWING_ARM

    if p.axis != SWING_ARM:
        raise ValueError(f"the numba peer models the paper's swing arm only, not {p.axis!r}")
    return np.array([np.nan if f == "axis" else float(v) for f, v in zip(p._fields, p)],
                    dtype=np.float64)


def pack_sensors(sp: SensorParams) -> np.ndarray:
    return np.array([sp.sigma_x, sp.sigma_v, sp.sigma_p, sp.v_channel_limit,
                     sp.bd_lowpass_hz], dtype=np.float64)


def pack_gains(g: ArcGains, model: PlantParams):
    """(scalars [kp, k2s, k3s, w2, w3], gamma, theta0, theta_min, theta_max) as float64, the
    entries a gains file leaves to the plant (theta3..6) resolved on the controller's model
    as the JAX controller resolves them."""
    g = resolve_theta(g, model)
    g = ArcGains(*(np.asarray(v, dtype=np.float64) for v in g))
    return (np.array([g.kp, g.k2s, g.k3s, g.w2, g.w3], dtype=np.float64),
            g.gamma.copy(), g.theta0.copy(), g.theta_min.copy(), g.theta_max.copy())


def reference_filter(wf: float, Ts: float):
    """(Ad (3,3), Bd (3,), jerk row a3 (3,), b3) of the (s + wf)^3 filter, exact ZOH."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-wf**3, -3.0 * wf**2, -3.0 * wf]])
    B = np.array([0.0, 0.0, wf**3])
    M = np.zeros((4, 4))
    M[:3, :3] = A
    M[:3, 3] = B
    E = expm(M * Ts)
    return E[:3, :3].copy(), E[:3, 3].copy(), A[2].copy(), float(B[2])


# ---- kinematics (hand-derived; JAX uses autodiff) -------------------------------------------
@njit(cache=True, inline="always")
def _kin(x, a, b, L0):
    """(dq/dx, d2q/dx2, d3q/dx3) of q(x) = arccos(c(L0 + x)) - const, c = (a^2+b^2-L^2)/(2ab)."""
    L = L0 + x
    ab = a * b
    c = (a * a + b * b - L * L) / (2.0 * ab)
    lo, hi = -1.0 + 1e-9, 1.0 - 1e-9
    if c < lo or c > hi:  # clipped in the JAX geometry: the angle is flat there
        return 0.0, 0.0, 0.0
    c1 = -L / ab
    c2 = -1.0 / ab
    r = 1.0 - c * c
    f1 = -1.0 / math.sqrt(r)
    f2 = -c / (r * math.sqrt(r))
    f3 = -(1.0 + 2.0 * c * c) / (r * r * math.sqrt(r))
    dq = f1 * c1
    d2q = f2 * c1 * c1 + f1 * c2
    d3q = f3 * c1 * c1 * c1 + 3.0 * f2 * c1 * c2
    return dq, d2q, d3q


@njit(cache=True, inline="always")
def _s(dp, w):
    return dp / math.sqrt(math.sqrt(dp * dp + w * w))  # as hydroarc_jax.numerics


@njit(cache=True, inline="always")
def _deriv(s, u, p, J, out):
    x, v, p1, p2, xv = s[0], s[1], s[2], s[3], s[4]
    spool = xv + p[iVOFF]
    dq, d2q, _ = _kin(x, p[iA], p[iB], p[iL0])
    m_eff = J * dq * dq
    strib = p[iFC] + (p[iFS] - p[iFC]) * math.exp(-((v / p[iVS]) ** 2))
    ff = strib * math.tanh(v / p[iEPS]) + p[iBV] * v
    stop = 0.0
    if x < 0.0:
        stop += -p[iSTOPK] * x - p[iSTOPC] * v
    if x > p[iSTROKE]:
        stop += -p[iSTOPK] * (x - p[iSTROKE]) - p[iSTOPC] * v
    force = p1 * p[iA1] - p2 * p[iA2] - ff - J * dq * d2q * v * v + p[iFDIST] + stop
    acc = force / m_eff
    w = p[iDPL]
    if spool >= 0.0:
        q1 = p[iKQ1] * spool * _s(p[iPS] - p1, w)
        q2 = p[iKQ2] * spool * _s(p2 - p[iPR], w)
    else:
        q1 = p[iKQ1] * spool * _s(p1 - p[iPR], w)
        q2 = p[iKQ2] * spool * _s(p[iPS] - p2, w)
    V1 = p[iVH1] + p[iA1] * x
    V2 = p[iVH2] - p[iA2] * x
    li = p[iCTM] * (p1 - p2)
    dp1 = p[iBETA] / V1 * (-p[iA1] * v - li - p[iCEM1] * (p1 - p[iPR]) + q1)
    dp2 = p[iBETA] / V2 * (p[iA2] * v + li - p[iCEM2] * (p2 - p[iPR]) - q2)
    if p1 <= 0.0 and dp1 < 0.0:
        dp1 = 0.0
    if p2 <= 0.0 and dp2 < 0.0:
        dp2 = 0.0
    wv = 2.0 * math.pi * p[iVHZ]
    out[0] = v
    out[1] = acc
    out[2] = dp1
    out[3] = dp2
    out[4] = wv * (u - xv)
    out[5] = 0.0


@njit(cache=True)
def _plant_step(s, u, Ts, p, J, n_sub, k1, k2, k3, k4, tmp):
    if u < -p[iUMAX]:
        u = -p[iUMAX]
    elif u > p[iUMAX]:
        u = p[iUMAX]
    dt = Ts / n_sub
    for _ in range(n_sub):
        _deriv(s, u, p, J, k1)
        for i in range(6):
            tmp[i] = s[i] + 0.5 * dt * k1[i]
        _deriv(tmp, u, p, J, k2)
        for i in range(6):
            tmp[i] = s[i] + 0.5 * dt * k2[i]
        _deriv(tmp, u, p, J, k3)
        for i in range(6):
            tmp[i] = s[i] + dt * k3[i]
        _deriv(tmp, u, p, J, k4)
        for i in range(6):
            s[i] = s[i] + (dt / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if s[2] < 0.0:
            s[2] = 0.0
        if s[3] < 0.0:
            s[3] = 0.0


# ---- ARC1 -------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _safe_sqrt(x):
    if x > 1e-12:
        return math.sqrt(x)
    return math.sqrt(1e-12)


@njit(cache=True)
def _arc_step(theta, y, ref, m, gs, gamma, th_min, th_max, Ts):
    """One ARC1 period; updates ``theta`` in place, returns u_V (saturated)."""
    kp, k2s, k3s, w2, w3 = gs[0], gs[1], gs[2], gs[3], gs[4]
    A1, A2 = m[iA1], m[iA2]
    kk = m[iKQ1] * SC4 * math.sqrt(SC3)
    Ac = A2 / A1
    kqc = m[iKQ2] / m[iKQ1]
    kv = m[iVH2] / m[iVH1]
    Ah1 = A1 / m[iVH1]
    Ah2 = A2 / m[iVH1]
    A1b = A1 / kk
    A2b = A2 / kk
    Psb = m[iPS] / SC3
    Prb = m[iPR] / SC3

    x1, x2 = y[0], y[1]
    x3, x4 = y[2] / SC3, y[3] / SC3
    xd, xd1, xd2, xd3 = ref[0], ref[1], ref[2], ref[3]
    th0, th1 = theta[0], theta[1]
    h1 = 1.0 / (1.0 + Ah1 * x1)
    h2 = 1.0 / (kv - Ah2 * x1)
    PL = x3 - Ac * x4

    dq, d2q, d3q = _kin(x1, m[iA], m[iB], m[iL0])
    cm = m[iJ0] / (SC3 * A1)
    m0b = cm * dq * dq
    pq = d2q / dq
    dm0b = cm * 2.0 * dq * d2q  # d m0b / dx1
    dpq = (d3q * dq - d2q * d2q) / (dq * dq)  # d pq / dx1
    x2hat_dot = th0 / m0b * PL - pq * x2 * x2 + th1 / m0b

    z1 = x1 - xd
    x2eq = xd1 - kp * z1
    z2 = x2 - x2eq
    x2eq_dot = xd2 - kp * (x2 - xd1)
    inner = x2eq_dot + pq * x2 * x2 - th1 / m0b
    alpha2a = m0b / th0 * inner
    alpha2 = alpha2a - k2s * z2
    # Partial derivatives of alpha2 (JAX: jvp). d(inner)/dx1 includes th1 m0b'/m0b^2.
    dinner_dx1 = dpq * x2 * x2 + th1 * dm0b / (m0b * m0b)
    da2_dx1 = dm0b / th0 * inner + m0b / th0 * dinner_dx1 - k2s * kp
    da2_dx2 = m0b / th0 * (-kp + 2.0 * pq * x2) - k2s
    da2_dxd = k2s * kp
    da2_dxd1 = m0b / th0 * kp + k2s
    da2_dxd2 = m0b / th0
    alpha2dot_c = (da2_dx1 * x2 + da2_dx2 * x2hat_dot + da2_dxd * xd1 + da2_dxd1 * xd2
                   + da2_dxd2 * xd3)

    z3 = PL - alpha2
    wr = w2 / w3
    phi3e = (wr * z2 * th0 / m0b
             - theta[2] * (A1b * h1 + A2b * Ac * h2) * x2
             - theta[3] * (h1 + Ac * h2) * (x3 - x4)
             - theta[4] * h1 * (x3 - Prb)
             + theta[5] * Ac * h2 * (x4 - Prb)
             - alpha2dot_c)
    alpha3a = -phi3e / theta[2]
    alpha3 = alpha3a - k3s * z3
    if alpha3 >= 0.0:
        g3 = _safe_sqrt(Psb - x3)
        g4 = kqc * _safe_sqrt(x4 - Prb)
    else:
        g3 = _safe_sqrt(x3 - Prb)
        g4 = kqc * _safe_sqrt(Psb - x4)
    den = h1 * g3 + Ac * h2 * g4
    if abs(den) < 1e-6:
        den = -1e-6 if den < 0.0 else 1e-6
    u = alpha3 / den
    u_V = SC4 * u
    if u_V < -m[iUMAX]:
        u_V = -m[iUMAX]
    elif u_V > m[iUMAX]:
        u_V = m[iUMAX]

    c3 = -(A1b * h1 + A2b * Ac * h2) * x2 + alpha3a
    phi2 = (alpha2a / m0b, 1.0 / m0b, 0.0, 0.0, 0.0, 0.0)
    phi3 = ((wr * z2 - da2_dx2 * PL) / m0b, -da2_dx2 / m0b, c3,
            -(h1 + Ac * h2) * (x3 - x4), -h1 * (x3 - Prb), Ac * h2 * (x4 - Prb))
    for i in range(6):
        tau = w2 * z2 * phi2[i] + w3 * z3 * phi3[i]
        t = theta[i] + Ts * gamma[i] * tau
        theta[i] = min(max(t, th_min[i]), th_max[i])
    return u_V


@njit(cache=True)
def _m0b(x1, m):
    dq, _, _ = _kin(x1, m[iA], m[iB], m[iL0])
    return m[iJ0] * dq * dq / (SC3 * m[iA1])


@njit(cache=True)
def _within_limits(s, p):
    for i in range(6):
        if not math.isfinite(s[i]):
            return False
    return (s[0] > -0.02 and s[0] < p[iSTROKE] + 0.02 and abs(s[1]) < 5.0
            and s[2] < 5.0 * p[iPS] and s[3] < 5.0 * p[iPS])


@njit(cache=True)
def simulate_one(p, m, sp, gs, gamma, theta0, th_min, th_max, Ad, Bd, a3, b3,
                 s0, x_ref, noise, Ts, n_sub, metrics, x_out):
    """One closed-loop rollout. Writes 8 metrics into ``metrics`` (rms, max, final error,
    rms/max vs xLd, max |u|, saturation fraction, diverged step or -1) and, if
    ``x_out.size`` > 0, the true position at each sample into ``x_out``."""
    T = x_ref.shape[0]
    J = p[iJ0] + J1_PER_KG * p[iPAY]
    s = s0.copy()
    k1 = np.empty(6)
    k2 = np.empty(6)
    k3 = np.empty(6)
    k4 = np.empty(6)
    tmp = np.empty(6)
    s_prev = np.empty(6)
    sig_x, sig_v, sig_p, vlim, lp_hz = sp[0], sp[1], sp[2], sp[3], sp[4]
    alp = math.exp(-2.0 * math.pi * lp_hz * Ts)

    # Sensor init, first measurement, controller and reference-filter init (Lemma 2).
    xm = s[0] + sig_x * noise[0, 0]
    vm = s[1] + sig_v * noise[0, 1]
    v0 = vm if abs(vm) < vlim else 0.0
    x_prev, f1, f2 = xm, v0, v0
    theta = theta0.copy()
    y = np.empty(4)
    f1_0 = alp * f1 + (1.0 - alp) * ((xm - x_prev) / Ts)
    f2_0 = alp * f2 + (1.0 - alp) * f1_0
    y[0] = xm
    y[1] = vm if abs(vm) < vlim else f2_0
    y[2] = s[2] + sig_p * noise[0, 2]
    y[3] = s[3] + sig_p * noise[0, 3]
    m0b_fixed = _m0b(y[0], m)  # ARC2 only; kept for symmetry with the JAX state
    dq, d2q, _ = _kin(y[0], m[iA], m[iB], m[iL0])
    m0b = m[iJ0] * dq * dq / (SC3 * m[iA1])
    pq = d2q / dq
    PL = y[2] / SC3 - (m[iA2] / m[iA1]) * (y[3] / SC3)
    r = np.empty(3)
    r[0] = y[0]
    r[1] = y[1]
    r[2] = theta[0] / m0b * PL - pq * y[1] * y[1] + theta[1] / m0b
    rn = np.empty(3)
    ref = np.empty(4)

    se2 = 0.0
    maxe = 0.0
    ser2 = 0.0
    maxer = 0.0
    maxu = 0.0
    nsat = 0.0
    laste = 0.0
    div_step = -1
    theta_prev = np.empty(6)
    for k in range(T):
        xld = x_ref[k]
        ref[0], ref[1], ref[2] = r[0], r[1], r[2]
        ref[3] = a3[0] * r[0] + a3[1] * r[1] + a3[2] * r[2] + b3 * xld
        for i in range(3):
            rn[i] = Ad[i, 0] * r[0] + Ad[i, 1] * r[1] + Ad[i, 2] * r[2] + Bd[i] * xld
        r[0], r[1], r[2] = rn[0], rn[1], rn[2]

        # Measure.
        xm = s[0] + sig_x * noise[k, 0]
        vc = s[1] + sig_v * noise[k, 1]
        diff = (xm - x_prev) / Ts
        f1n = alp * f1 + (1.0 - alp) * diff
        f2n = alp * f2 + (1.0 - alp) * f1n
        y[0] = xm
        y[1] = vc if abs(vc) < vlim else f2n
        y[2] = s[2] + sig_p * noise[k, 2]
        y[3] = s[3] + sig_p * noise[k, 3]
        x_prev, f1, f2 = xm, f1n, f2n

        for i in range(6):
            theta_prev[i] = theta[i]
            s_prev[i] = s[i]
        u_V = _arc_step(theta, y, ref, m, gs, gamma, th_min, th_max, Ts)
        if not math.isfinite(u_V):
            u_V = 0.0
        _plant_step(s, u_V, Ts, p, J, n_sub, k1, k2, k3, k4, tmp)
        if div_step >= 0 or not _within_limits(s, p):
            if div_step < 0:
                div_step = k
            for i in range(6):
                s[i] = s_prev[i]
                theta[i] = theta_prev[i]

        if x_out.size > 0:
            x_out[k] = s_prev[0]
        e = s_prev[0] - ref[0]
        er = s_prev[0] - xld
        se2 += e * e
        maxe = max(maxe, abs(e))
        ser2 += er * er
        maxer = max(maxer, abs(er))
        maxu = max(maxu, abs(u_V))
        if abs(u_V) >= 0.999 * p[iUMAX]:
            nsat += 1.0
        laste = e
    metrics[0] = math.sqrt(se2 / T)
    metrics[1] = maxe
    metrics[2] = abs(laste)
    metrics[3] = math.sqrt(ser2 / T)
    metrics[4] = maxer
    metrics[5] = maxu
    metrics[6] = nsat / T
    metrics[7] = div_step
    return m0b_fixed


@njit(cache=True, parallel=True)
def simulate_batch(P, m, sp, gs, gamma, theta0, th_min, th_max, Ad, Bd, a3, b3,
                   s0, x_ref, noise, Ts, n_sub, record):
    """Scenario batch, ``prange`` over scenarios. P: (B, n_params) truth plants (one row per
    scenario), noise: (B, T, 4). Returns (metrics (B, 8), x (B, T) or (B, 0))."""
    B = P.shape[0]
    T = x_ref.shape[0]
    out = np.empty((B, 8))
    xs = np.empty((B, T if record else 0))
    for b in prange(B):
        simulate_one(P[b], m, sp, gs, gamma, theta0, th_min, th_max, Ad, Bd, a3, b3,
                     s0, x_ref, noise[b], Ts, n_sub, out[b], xs[b])
    return out, xs


def run(truth_batch, model: PlantParams, gains: ArcGains, sensor_params: SensorParams,
        state0, x_ref, noise, Ts=1e-3, n_substeps=4, record=False):
    """Convenience wrapper: ``truth_batch`` is a list of PlantParams (one per scenario),
    ``noise`` (B, T, 4). Returns (metrics (B, 8), x (B, T) or None)."""
    P = np.stack([pack_plant(p) for p in truth_batch])
    gs, gamma, theta0, th_min, th_max = pack_gains(gains, model)
    Ad, Bd, a3, b3 = reference_filter(float(gains.wf), Ts)
    met, xs = simulate_batch(P, pack_plant(model), pack_sensors(sensor_params), gs, gamma,
                             theta0, th_min, th_max, Ad, Bd, a3, b3,
                             np.asarray(state0, dtype=np.float64),
                             np.asarray(x_ref, dtype=np.float64),
                             np.ascontiguousarray(noise, dtype=np.float64), float(Ts),
                             int(n_substeps), bool(record))
    return met, (xs if record else None)
