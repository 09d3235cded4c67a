"""Identification benchmarks: time on the bundled logs, interval coverage over seeded
repetitions, and the speedup of the jit/vmap dynamic fit over scipy least_squares + solve_ivp.

    PYTHONPATH=. .venv/bin/python benchmarks/identify.py --time
    PYTHONPATH=. .venv/bin/python benchmarks/identify.py --coverage 20
    PYTHONPATH=. .venv/bin/python benchmarks/identify.py --scipy --scipy-logs 1

Results are printed and written to benchmarks/results/identify_*.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import hydroarc_jax  # noqa: E402,F401
from hydroarc_jax import jsonfiles, plant_files  # noqa: E402
from hydroarc.synth_logs import default_truth, synth_logs  # noqa: E402
from identification import IdentifyConfig, identify, load_logs  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
COVERED = ("kq1", "kq2", "beta_e", "Fc", "Fs", "vs", "b_v", "valve_hz")


def _save(name, doc):
    RESULTS.mkdir(exist_ok=True)
    doc["machine"] = {"python": platform.python_version(), "cpu_count": __import__("os").cpu_count(),
                      "jax": __import__("jax").__version__}
    (RESULTS / f"identify_{name}.json").write_text(json.dumps(doc, indent=2) + "\n")


def bench_time():
    logs = jsonfiles.data_path("logs")
    t0 = time.perf_counter()
    res = identify([logs])
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    identify([logs])
    warm = time.perf_counter() - t0
    dyn = res.fit["dynamic"]
    doc = {"logs": 12, "samples": int(sum(len(lg) for lg in res.logs)), "cold_s": cold,
           "warm_s": warm, "iterations": dyn["iterations"], "segments": dyn["n_segments"]}
    print(f"identify bundled set ({doc['samples']} samples, {doc['segments']} segments): "
          f"{cold:.1f} s first call (with compilation), {warm:.1f} s second call, "
          f"{dyn['iterations']} LM iterations")
    _save("time", doc)


def bench_coverage(reps: int, first_seed: int = 1, segment_s: float | None = None):
    truth = default_truth()
    hits = {k: 0 for k in COVERED}
    n = {k: 0 for k in COVERED}
    rows = []
    for i, seed in enumerate(range(first_seed, first_seed + reps)):
        t0 = time.perf_counter()
        logs = synth_logs(None, seed=seed)
        res = identify(logs, IdentifyConfig(segment_s=segment_s) if segment_s else None)
        row = {"seed": seed, "seconds": time.perf_counter() - t0, "verdict": res.status,
               "status": res.fit["dynamic"]["status"], "rel_error": {}, "covered": {},
               "rel_half_width": {}}
        for k in COVERED:
            if k not in res.intervals:
                continue
            lo, hi = res.intervals[k]
            t = getattr(truth, k)
            row["rel_error"][k] = float(getattr(res.params, k) / t - 1.0)
            row["covered"][k] = bool(lo <= t <= hi)
            row["rel_half_width"][k] = float((hi - lo) / 2 / abs(getattr(res.params, k)))
            n[k] += 1
            hits[k] += row["covered"][k]
        rows.append(row)
        print(f"[{i + 1}/{reps}] seed {seed}: " + ", ".join(
            f"{k} {row['rel_error'][k] * 100:+.3f}%{'' if row['covered'][k] else ' (miss)'}"
            for k in row["rel_error"]) + f"  ({row['seconds']:.1f} s)", flush=True)
    cov = {k: hits[k] / n[k] for k in COVERED if n[k]}
    worst = {k: max(abs(r["rel_error"][k]) for r in rows if k in r["rel_error"]) for k in cov}
    print("coverage of the 95 % intervals: " + ", ".join(f"{k} {c:.0%}" for k, c in cov.items()))
    print("worst relative error: " + ", ".join(f"{k} {w * 100:.3f}%" for k, w in worst.items()))
    _save("coverage", {"reps": reps, "segment_s": segment_s, "coverage": cov,
                       "worst_rel_error": worst, "runs": rows})


# -- the same dynamic fit with scipy least_squares + solve_ivp ---------------------------------

def _np_kinematics(x, p):
    a, b = p.a, p.b
    L = p.L0 + x
    c = (a * a + b * b - L * L) / (2 * a * b)
    s = np.sqrt(1.0 - c * c)
    dq = L / (a * b * s)
    d2q = 1.0 / (a * b * s) - L * L * c / ((a * b) ** 2 * s**3)
    return dq, d2q


def _np_rhs(p, xv_u):
    """numpy twin of hydroarc_jax.plant.derivative (first-order valve), for solve_ivp."""
    J = p.J0 + p.J1
    w = 2 * np.pi * p.valve_hz

    def sroot(dp):
        return dp / (dp * dp + p.dp_laminar**2) ** 0.25

    def f(t, s):
        x, v, p1, p2, xv = s
        u = xv_u(t)
        dq, d2q = _np_kinematics(x, p)
        ff = (p.Fc + (p.Fs - p.Fc) * np.exp(-((v / p.vs) ** 2))) * np.tanh(v / p.eps_v) + p.b_v * v
        stop = 0.0
        if x < 0:
            stop = -p.stop_k * x - p.stop_c * v
        elif x > p.stroke:
            stop = -p.stop_k * (x - p.stroke) - p.stop_c * v
        acc = (p1 * p.A1 - p2 * p.A2 - ff - J * dq * d2q * v * v + p.f_dist + stop) / (J * dq * dq)
        spool = xv + p.valve_offset
        if spool >= 0:
            q1, q2 = p.kq1 * spool * sroot(p.Ps - p1), p.kq2 * spool * sroot(p2 - p.Pr)
        else:
            q1, q2 = p.kq1 * spool * sroot(p1 - p.Pr), p.kq2 * spool * sroot(p.Ps - p2)
        V1, V2 = p.Vh1 + p.A1 * x, p.Vh2 - p.A2 * x
        dp1 = p.beta_e / V1 * (-p.A1 * v + q1)
        dp2 = p.beta_e / V2 * (p.A2 * v - q2)
        if p1 <= 0 and dp1 < 0:
            dp1 = 0.0
        if p2 <= 0 and dp2 < 0:
            dp2 = 0.0
        return [v, acc, dp1, dp2, w * (u - xv)]

    return f


def bench_scipy(n_logs: int, rtol: float, max_nfev: int = 30):
    from scipy.integrate import solve_ivp
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    from identification import dynamic_fit as dfit
    from identification.segments import make_segments, noise_std
    from identification.static_fit import static_stage, valve_state
    from identification.windows import find_windows

    base = plant_files.load_params()
    all_logs = load_logs([jsonfiles.data_path("logs")])
    order = ("ext_v080p00mmps", "ret_v080p00mmps", "ext_v150p00mmps", "ret_v150p00mmps")
    logs = [lg for name in order for lg in all_logs if lg.name == name][:n_logs]
    ctx = [lg.context(base) for lg in logs]
    wins = [w for i, lg in enumerate(logs) for w in find_windows(lg, i)]
    st = static_stage(logs, wins, base, ctx)
    segs = make_segments(logs, ctx, length=500, prefix=300)  # identify's default 0.5 s
    sigma = noise_std(logs)
    names = dfit.DEFAULT_FREE
    S, L = segs.u.shape
    Ts = logs[0].Ts
    p_init = dfit.initial_values(names, st.params)
    prob = dfit.FitProblem(names, st.params, p_init, segs, sigma, Ts)
    print(f"scipy comparison on {n_logs} logs: {S} segments of {L} samples, "
          f"{len(names)} parameters + {4 * S} initial states")

    # JAX: compile, then time the fit from the static estimates.
    solver = dfit.Solver(prob)
    t0 = time.perf_counter()
    solver.blocks(np.zeros(len(names)), np.zeros((S, 4))).A.block_until_ready()
    solver.cost(np.zeros(len(names)), np.zeros((S, 4)))
    t_compile = time.perf_counter() - t0
    t0 = time.perf_counter()
    lm = dfit.levenberg_marquardt(solver, np.zeros(len(names)), np.ones(len(names), bool))
    t_jax = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(3):
        solver.blocks(lm.theta, lm.deltas).A.block_until_ready()
    t_jac_jax = (time.perf_counter() - t0) / 3
    jax_vals = dfit.physical_values(lm.theta, prob)

    # scipy: same residuals (log-parametrised globals, scaled initial states), Jacobian by
    # finite differences grouped with the known sparsity (one column group per global,
    # plus four for all the initial states at once).
    xv_logs = [valve_state(lg.u, Ts, st.params) for lg in logs]
    t_s = np.arange(L) * Ts

    def residuals(z):
        th, dl = z[:len(names)], z[len(names):].reshape(S, 4)
        vals = {n: (p_init[i] * np.exp(th[i])) for i, n in enumerate(names)}
        out = []
        for s in range(S):
            p = st.params._replace(**vals, payload_kg=segs.payload_kg[s], Ps=segs.Ps[s], Pr=segs.Pr[s])
            u = segs.u[s]
            xv0 = xv_logs[segs.log_index[s]][segs.start[s]]
            s0 = np.concatenate([segs.state0[s] + dfit.STATE_SCALE * dl[s], [xv0]])
            zoh = lambda t, u=u: u[min(L - 1, int(t / Ts + 1e-9))]
            sol = solve_ivp(_np_rhs(p, zoh), (0.0, t_s[-1]), s0, t_eval=t_s, method="RK45",
                            rtol=rtol, atol=[1e-9, 1e-8, 1.0, 1.0, 1e-8], max_step=Ts)
            y = sol.y[[0, 2, 3]].T if sol.success else np.full((L, 3), 1e6)
            out.append(((y - segs.meas[s]) / sigma * segs.mask[s][:, None]).ravel())
        return np.concatenate(out)

    G = len(names)
    sp = lil_matrix((S * L * 3, G + 4 * S), dtype=int)
    for s in range(S):
        sp[s * L * 3:(s + 1) * L * 3, :G] = 1
        sp[s * L * 3:(s + 1) * L * 3, G + 4 * s:G + 4 * s + 4] = 1
    z0 = np.zeros(G + 4 * S)
    t0 = time.perf_counter()
    r0 = residuals(z0)
    t_res = time.perf_counter() - t0
    print(f"  one scipy residual evaluation: {t_res:.2f} s (JAX Jacobian + residual blocks: "
          f"{t_jac_jax:.3f} s)", flush=True)
    t0 = time.perf_counter()
    ls = least_squares(residuals, z0, jac_sparsity=sp, method="trf", x_scale="jac",
                       ftol=1e-8, xtol=1e-8, max_nfev=max_nfev)
    t_scipy = time.perf_counter() - t0
    sc_vals = {n: p_init[i] * np.exp(ls.x[i]) for i, n in enumerate(names)}
    doc = {"n_logs": n_logs, "segments": S, "samples_per_segment": L, "rtol": rtol,
           "jax": {"compile_s": t_compile, "fit_s": t_jax, "iterations": lm.iterations,
                   "cost": lm.cost, "jacobian_s": t_jac_jax, "values": jax_vals},
           "scipy": {"fit_s": t_scipy, "nfev": int(ls.nfev), "cost": float(2 * ls.cost),
                     "residual_s": t_res, "values": {k: float(v) for k, v in sc_vals.items()},
                     "cost_at_start": float(r0 @ r0)},
           "speedup_fit": t_scipy / t_jax, "speedup_fit_incl_compile": t_scipy / (t_jax + t_compile),
           # One Gauss-Newton linearisation: JAX's blocks against scipy's grouped finite
           # differences (one residual per global parameter plus four for the initial states).
           "speedup_jacobian": (G + 4 + 1) * t_res / t_jac_jax,
           "scipy_converged": bool(ls.status > 0), "scipy_message": ls.message}
    print(f"  JAX LM: {t_jax:.2f} s ({lm.iterations} iterations, cost {lm.cost:.1f}; compile "
          f"{t_compile:.1f} s once)")
    print(f"  scipy least_squares + solve_ivp: {t_scipy:.1f} s ({ls.nfev} evaluations, cost "
          f"{2 * ls.cost:.1f})")
    print(f"  speedup: {doc['speedup_fit']:.0f}x (fit; scipy {'converged' if ls.status > 0 else 'stopped at max_nfev'}), "
          f"{doc['speedup_fit_incl_compile']:.1f}x including the one-off compilation, "
          f"{doc['speedup_jacobian']:.0f}x per linearisation (Jacobian + residual)")
    for k in names:
        print(f"    {k:7s} JAX {jax_vals[k]:.6g}   scipy {sc_vals[k]:.6g}   "
              f"diff {(sc_vals[k] / jax_vals[k] - 1) * 100:+.3f}%")
    _save("scipy", doc)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--time", action="store_true", help="time identify on the bundled logs")
    ap.add_argument("--coverage", type=int, metavar="N", help="N seeded repetitions (issue: 20)")
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--segment-s", type=float, default=None, help="segment length (default: identify's)")
    ap.add_argument("--scipy", action="store_true", help="speedup over least_squares + solve_ivp")
    ap.add_argument("--scipy-logs", type=int, default=1, help="logs in the scipy comparison")
    ap.add_argument("--max-nfev", type=int, default=30, help="scipy least_squares evaluation limit")
    ap.add_argument("--rtol", type=float, default=1e-6, help="solve_ivp rtol")
    a = ap.parse_args(argv)
    if not (a.time or a.coverage or a.scipy):
        a.time = True
    if a.time:
        bench_time()
    if a.coverage:
        bench_coverage(a.coverage, a.first_seed, a.segment_s)
    if a.scipy:
        bench_scipy(a.scipy_logs, a.rtol, a.max_nfev)


if __name__ == "__main__":
    main()
