"""SciPy peer: one scenario with ``solve_ivp`` and a zero-order-hold control loop.

What a typical user writes first: a Python loop over control periods that measures, runs the
controller and then calls ``scipy.integrate.solve_ivp`` over one period with the command
held. The plant right-hand side and ARC1 are the numba peer's functions run as plain
interpreted Python (``.py_func``), so the model is the same line for line; only the
integrator differs (adaptive RK45 instead of fixed RK4 sub-steps), which is why its
trajectory agrees with the JAX rollout to the integrator tolerance, not to rounding.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from benchmarks.peers import numba_arc as nb
from hydroarc_jax.params import ArcGains, PlantParams, SensorParams

#: Absolute tolerances per state component (x m, v m/s, p1 Pa, p2 Pa, xv V, xv' V/s).
ATOL = np.array([1e-9, 1e-8, 1.0, 1.0, 1e-7, 1e-5])


def simulate(truth: PlantParams, model: PlantParams, gains: ArcGains,
             sensor_params: SensorParams, state0, x_ref, noise, Ts=1e-3, rtol=1e-7,
             method="RK45"):
    """Closed loop over ``len(x_ref)`` samples. Returns (x (T,) true position at each
    sample, max |x - x1d|, number of right-hand-side evaluations)."""
    p = nb.pack_plant(truth)
    m = nb.pack_plant(model)
    sp = nb.pack_sensors(sensor_params)
    gs, gamma, theta0, th_min, th_max = nb.pack_gains(gains, model)
    Ad, Bd, a3, b3 = nb.reference_filter(float(gains.wf), Ts)
    J = p[nb.iJ0] + nb.J1_PER_KG * p[nb.iPAY]
    deriv = nb._deriv.py_func
    arc_step = nb._arc_step.py_func
    x_ref = np.asarray(x_ref, dtype=float)
    noise = np.asarray(noise, dtype=float)
    T = x_ref.shape[0]
    s = np.asarray(state0, dtype=float).copy()
    sig_x, sig_v, sig_p, vlim, lp_hz = sp
    alp = math.exp(-2.0 * math.pi * lp_hz * Ts)

    # Sensor, controller and reference-filter initialisation as in the JAX rollout.
    xm = s[0] + sig_x * noise[0, 0]
    vm = s[1] + sig_v * noise[0, 1]
    v0 = vm if abs(vm) < vlim else 0.0
    x_prev, f1, f2 = xm, v0, v0
    f1_0 = alp * f1 + (1.0 - alp) * 0.0
    f2_0 = alp * f2 + (1.0 - alp) * f1_0
    y = np.array([xm, vm if abs(vm) < vlim else f2_0,
                  s[2] + sig_p * noise[0, 2], s[3] + sig_p * noise[0, 3]])
    dq, d2q, _ = nb._kin.py_func(y[0], m[nb.iA], m[nb.iB], m[nb.iL0])
    m0b = m[nb.iJ0] * dq * dq / (nb.SC3 * m[nb.iA1])
    PL = y[2] / nb.SC3 - (m[nb.iA2] / m[nb.iA1]) * (y[3] / nb.SC3)
    theta = theta0.copy()
    r = np.array([y[0], y[1], theta[0] / m0b * PL - d2q / dq * y[1] ** 2 + theta[1] / m0b])

    xs = np.empty(T)
    nfev = 0
    max_err = 0.0
    out = np.empty(6)
    for k in range(T):
        ref = np.array([r[0], r[1], r[2], a3 @ r + b3 * x_ref[k]])
        r = Ad @ r + Bd * x_ref[k]
        xm = s[0] + sig_x * noise[k, 0]
        vc = s[1] + sig_v * noise[k, 1]
        f1 = alp * f1 + (1.0 - alp) * ((xm - x_prev) / Ts)
        f2 = alp * f2 + (1.0 - alp) * f1
        x_prev = xm
        y[:] = (xm, vc if abs(vc) < vlim else f2,
                s[2] + sig_p * noise[k, 2], s[3] + sig_p * noise[k, 3])
        u = arc_step(theta, y, ref, m, gs, gamma, th_min, th_max, Ts)
        u = min(max(u, -p[nb.iUMAX]), p[nb.iUMAX])
        xs[k] = s[0]
        max_err = max(max_err, abs(s[0] - ref[0]))

        def rhs(t, st, u=u):
            deriv(st, u, p, J, out)
            return out.copy()

        sol = solve_ivp(rhs, (k * Ts, (k + 1) * Ts), s, method=method, rtol=rtol, atol=ATOL)
        nfev += sol.nfev
        s = sol.y[:, -1].copy()
        s[2] = max(s[2], 0.0)
        s[3] = max(s[3], 0.0)
    return xs, max_err, nfev
