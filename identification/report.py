"""The fit report: report.md and its figures (matplotlib, Agg, outside traced code).

Figures: the friction curve (points from the steady windows with their standard errors, the
static and the final fit: the paper's Fig. 5), the static flow maps, measured against
simulated x, p1, p2 per log (the multiple-shooting segments), the residuals, and the held-out
logs' predictions. Every file is rendered in memory first and then written atomically, so a
failure leaves no half-written report.
"""

from __future__ import annotations

import io as _io
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hydroarc_jax import jsonfiles

from .static_fit import friction_model

_LABELS = {"kq1": "m^3/(s sqrt(Pa) V)", "kq2": "m^3/(s sqrt(Pa) V)", "beta_e": "Pa", "Fc": "N",
           "Fs": "N", "vs": "m/s", "b_v": "N s/m", "valve_hz": "Hz", "valve_zeta": "-", "valve_offset": "V",
           "Ctm": "m^3/(s Pa)", "Cem1": "m^3/(s Pa)", "Cem2": "m^3/(s Pa)"}


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return buf.getvalue()


def friction_figure(res) -> bytes:
    st = res.static
    v = np.array([d.v for d in st.data])
    F = np.array([d.force for d in st.data])
    se = np.array([d.force_se for d in st.data])
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot(111)
    ax.errorbar(v, F, yerr=1.96 * se, fmt="o", ms=4, color="k", capsize=2,
                label="steady windows (95 % bars)")
    vv = np.linspace(-1.1 * np.abs(v).max(), 1.1 * np.abs(v).max(), 801)
    for p, lab, sty in ((res.initial, "initial", ":"), (st.params, "static fit", "--"),
                        (res.params, "identified", "-")):
        ax.plot(vv, friction_model(vv, p.Fc, p.Fs, p.vs, p.b_v, p.eps_v), sty, label=lab)
    ax.set_xlabel("velocity v (m/s)")
    ax.set_ylabel("friction force F(v) = p1 A1 - p2 A2 - inertial (N)")
    ax.set_title("Friction curve (Stribeck + Coulomb + viscous)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _png(fig)


def flow_figure(res) -> bytes:
    st, p = res.static, res.params
    fig = Figure(figsize=(10, 4))
    for k, (attr, area, qc, kq, title) in enumerate((
            ("r1", p.A1, "q_c1", "kq1", "cap side: A1 v = kq1 xv s(dP1)"),
            ("r2", p.A2, "q_c2", "kq2", "rod side: A2 v = kq2 xv s(dP2)"))):
        ax = fig.add_subplot(1, 2, k + 1)
        r = np.array([getattr(d, attr) for d in st.data])
        y = np.array([area * d.v + getattr(d, qc) for d in st.data])
        ext = np.array([d.v > 0 for d in st.data])
        ax.plot(r[ext], y[ext] * 1e3, "o", label="extending")
        ax.plot(r[~ext], y[~ext] * 1e3, "s", label="retracting")
        rr = np.linspace(r.min(), r.max(), 3)
        ax.plot(rr, getattr(p, kq) * rr * 1e3, "-", label=f"identified {kq} = {getattr(p, kq):.4g}")
        ax.plot(rr, getattr(st.params, kq) * rr * 1e3, "--", label="static fit")
        ax.set_xlabel("xv s(dP)  (V sqrt(Pa))")
        ax.set_ylabel("flow (l/s)")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _png(fig)


def log_figure(log, sim, title) -> bytes:
    fig = Figure(figsize=(9, 6.5))
    chans = (("x", 1e3, "x (mm)"), ("p1", 1e-5, "p1 (bar)"), ("p2", 1e-5, "p2 (bar)"))
    for i, (name, scale, lab) in enumerate(chans):
        ax = fig.add_subplot(3, 1, i + 1)
        ax.plot(log.t, getattr(log, name) * scale, color="0.6", lw=0.6, label="measured")
        ax.plot(log.t, sim[:, i] * scale, color="C3", lw=0.9, label="simulated (segments)")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.set_title(title, fontsize=10)
            ax.legend(fontsize=7, loc="best")
    ax.set_xlabel("t (s)")
    return _png(fig)


def residual_figure(res) -> bytes:
    sigma = np.array([res.fit["noise_std"][k] for k in ("x_m", "p1_Pa", "p2_Pa")])
    fig = Figure(figsize=(11, 6))
    names = ("x", "p1", "p2")
    for i, name in enumerate(names):
        r_all, t_all = [], []
        offset = 0.0
        for lg, sim in zip(res.logs, res.diagnostics["stitched"]):
            meas = getattr(lg, name)
            ok = np.isfinite(sim[:, i])
            r_all.append((sim[ok, i] - meas[ok]) / sigma[i])
            t_all.append(lg.t[ok] + offset)
            offset += lg.t[-1] + lg.Ts
        r = np.concatenate(r_all)
        t_cat = np.concatenate(t_all)
        fin = np.isfinite(r)
        r, t_cat = r[fin], t_cat[fin]
        if r.size == 0:  # a failed simulation: nothing to draw, say so
            r, t_cat = np.zeros(1), np.zeros(1)
        ax = fig.add_subplot(2, 3, i + 1)
        ax.hist(r, bins=80, density=True, color="C0", alpha=0.7)
        z = np.linspace(-4.5, 4.5, 200)
        ax.plot(z, np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi), "k-", lw=1, label="N(0, 1)")
        ax.set_title(f"{name}: residual / noise std (std {r.std():.3f})", fontsize=9)
        ax.legend(fontsize=7)
        ax2 = fig.add_subplot(2, 3, i + 4)
        ax2.plot(t_cat, r, ",", color="C0")
        ax2.set_xlabel("time, logs end to end (s)")
        ax2.set_ylabel("residual / std")
        ax2.grid(alpha=0.3)
    return _png(fig)


def _fmt(v, unit=""):
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:.5g}"


def report_markdown(res, figures: dict, free: dict | None = None) -> str:
    fit = res.fit
    dyn = fit["dynamic"]
    st = res.static
    synthetic = any(lg.metadata.get("synthetic") for lg in res.logs)
    out = ["# Identification report", ""]
    if synthetic:
        out += ["> The logs are marked **synthetic** (generated by `hydroarc synth-logs`).", ""]
    out += [f"Logs: {len(res.logs)}; steady windows: {len(res.windows)}; sample time "
            f"{fit['sample_time_s'] * 1e3:.3g} ms. Noise estimated from the logs: x "
            f"{fit['noise_std']['x_m'] * 1e3:.3g} mm, p1 {fit['noise_std']['p1_Pa'] / 1e5:.3g} bar, "
            f"p2 {fit['noise_std']['p2_Pa'] / 1e5:.3g} bar.", ""]
    verdict = {"ok": "**ok**: the residuals are at the sensor noise and every check passed",
               "warning": "**warning**: usable, but read the reasons",
               "failed": "**FAILED**: do not use these parameters (tune and pipeline refuse this "
                         "file unless forced)"}[res.status]
    out += [f"## Verdict: {res.status}", "", verdict + ".", ""]
    if res.reasons:
        out += [f"- {r}" for r in res.reasons] + [""]
    status = dyn["status"]
    line = f"Dynamic stage: **{status}**"
    if status == "ok":
        line += (f" after {dyn['iterations']} Levenberg-Marquardt iterations (converged: "
                 f"{dyn['converged']}), residual variance {dyn['residual_variance']:.4f} (1 = the "
                 f"residuals are exactly as large as the sensor noise), {dyn['n_segments']} segments "
                 f"of {dyn['segment_samples']} samples.")
    elif status == "failed":
        line += f": {dyn.get('reason', '')}"
    out += [line, ""]
    if res.warnings:
        out += ["## Warnings", ""] + [f"- {w}" for w in res.warnings] + [""]
    out += ["## Parameters", "",
            "| parameter | unit | initial | static stage | identified | std. error | rel. | 95 % interval |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    names = [n for n in _LABELS if n in res.std_errors or n in dyn.get("not_identified", {})
             or n in fit.get("fixed", {}) or n in res.held]
    for n in names:
        v = float(getattr(res.params, n))
        se = res.std_errors.get(n)
        iv = res.intervals.get(n)
        rel = f"{se / abs(v):.2%}" if se is not None and v else "-"
        ivs = f"[{iv[0]:.5g}, {iv[1]:.5g}]" if iv else "-"
        if n in res.held:
            h = res.held[n]
            rel = "not identifiable: held at prior"
            se = h["prior_std"]
            ivs = (f"prior [{h['value'] - 1.959964 * se:.5g}, {h['value'] + 1.959964 * se:.5g}] "
                   f"({h['source']})")
        if n in fit.get("fixed", {}):
            rel = "fixed"
        static_v = getattr(st.params, n) if st is not None else None
        out.append(f"| {n} | {_LABELS[n]} | {_fmt(getattr(res.initial, n))} | "
                   f"{_fmt(static_v)} | {_fmt(v)} | {_fmt(se)} | {rel} | {ivs} |")
    out.append("")
    basis = {"robust": "the widest of the Gauss-Newton, segment-sandwich and log-sandwich "
                       "intervals, per parameter",
             "gauss-newton": "Gauss-Newton s^2 (J^T J)^-1",
             "segments": "cluster-robust sandwich over the fit's segments",
             "logs": "cluster-robust sandwich over the logs (Student-t quantile)"}
    if dyn.get("covariance"):
        out += [f"Intervals (95 %): {basis.get(dyn['covariance'], dyn['covariance'])}."]
    if res.held:
        if res.conditional_on and set(res.held) <= set(res.conditional_on):
            out += [f"**The intervals are conditional** on the held values of "
                    f"{', '.join(sorted(res.held))} (their prior uncertainty is not carried)."]
        else:
            out += [f"The prior uncertainty of the held parameter(s) {', '.join(sorted(res.held))} "
                    "is propagated into the other intervals (first order)."]
    fixed_cond = [n for n in res.conditional_on if n not in res.held]
    if fixed_cond:
        out += [f"The intervals are conditional on the fixed value(s) of {', '.join(fixed_cond)}."]
    out.append("")
    if st is not None and st.flow.per_direction:
        pd = st.flow.per_direction
        out += ["Static flow gains per direction: " + ", ".join(
            f"{k} = {pd[k]:.5g} +- {pd[k + '_se']:.2g}" for k in pd if not k.endswith("_se")), ""]
    corr = res.correlation
    if corr:
        cn = corr["names"]
        out += ["## Correlation of the estimates", "", "| | " + " | ".join(cn) + " |",
                "| --- " * (len(cn) + 1) + "|"]
        for i, n in enumerate(cn):
            out.append(f"| {n} | " + " | ".join(f"{c:+.2f}" for c in corr["matrix"][i]) + " |")
        out.append("")
    out += ["## Fit per log", "",
            "NRMSE = RMS(simulated - measured) / std(measured) over the log; the simulation restarts "
            "each segment from its (estimated) initial state and is driven by the logged command.", "",
            "| log | NRMSE x | NRMSE p1 | NRMSE p2 | RMS x (mm) | RMS p1 (bar) | RMS p2 (bar) |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, m in fit["nrmse"].items():
        r = fit["rms"][name]
        out.append(f"| {name} | {_fmt(m['x'])} | {_fmt(m['p1'])} | {_fmt(m['p2'])} | "
                   f"{r['x_m'] * 1e3:.3f} | {r['p1_Pa'] / 1e5:.3f} | {r['p2_Pa'] / 1e5:.3f} |")
    out.append("")
    if free:
        out += ["## Free-run fit per log", "",
                "The same NRMSE with the simulation run from the first fit sample of each log to "
                "its end without a restart, driven by the logged command: the model on its own "
                "(the table above restarts every segment from the measurements). Position drifts "
                "in an open-loop free run with any flow-gain or null error, since it integrates "
                "them; `hydroarc replay` runs a logged closed-loop run with its controller "
                "instead.", "",
                "| log | free run NRMSE x | free run NRMSE p1 | free run NRMSE p2 | "
                "multiple shooting NRMSE x | p1 | p2 |",
                "| --- | --- | --- | --- | --- | --- | --- |"]
        for name, m in free.items():
            ms = fit["nrmse"].get(name, {})
            out.append(f"| {name} | {_fmt(m['x'])} | {_fmt(m['p1'])} | {_fmt(m['p2'])} | "
                       f"{_fmt(ms.get('x'))} | {_fmt(ms.get('p1'))} | {_fmt(ms.get('p2'))} |")
        out.append("")
    if "validation" in fit:
        out += ["## Held-out logs (prediction)", "",
                "Predicted with the identified parameters, each segment started from the measured "
                "state (nothing fitted to these logs).", "",
                "| log | NRMSE x | NRMSE p1 | NRMSE p2 | RMS x (mm) | RMS p1 (bar) | RMS p2 (bar) |",
                "| --- | --- | --- | --- | --- | --- | --- |"]
        for name, m in fit["validation"]["nrmse"].items():
            r = fit["validation"]["rms"][name]
            out.append(f"| {name} | {_fmt(m['x'])} | {_fmt(m['p1'])} | {_fmt(m['p2'])} | "
                       f"{r['x_m'] * 1e3:.3f} | {r['p1_Pa'] / 1e5:.3f} | {r['p2_Pa'] / 1e5:.3f} |")
        out.append("")
    wh = fit.get("whiteness")
    if wh and wh.get("per_log"):
        out += ["## Residual whiteness", "",
                f"Ljung-Box test of the residuals per log and channel over {wh['lags']} lags "
                f"(pairs inside one segment); lag-1 autocorrelation and p-value. p < "
                f"{wh['p_threshold']:g} (marked *) says the residuals are not white: the model "
                f"misses structure. {wh['failing']} of {wh['tested']} series fail.", "",
                "| log | rho1 x | p x | rho1 p1 | p p1 | rho1 p2 | p p2 |",
                "| --- | --- | --- | --- | --- | --- | --- |"]
        for name, d in wh["per_log"].items():
            cells = []
            for c in ("x", "p1", "p2"):
                e = d.get(c)
                cells += ([f"{e['rho1']:+.3f}", f"{e['p']:.2g}" + ("" if e["white"] else " *")]
                          if e else ["-", "-"])
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        out.append("")
    out += ["## Steady windows (friction points)", "",
            "| log | samples | v (m/s) | F (N) | s.e. (N) | p1 (bar) | p2 (bar) | mean u (V) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for d in (st.data if st is not None else []):
        out.append(f"| {d.log_name} | {d.window.n} | {d.v:.5f} | {d.force:.1f} | {d.force_se:.1f} | "
                   f"{d.p1 / 1e5:.2f} | {d.p2 / 1e5:.2f} | {d.u:.3f} |")
    out += ["", "## Figures", ""]
    for fname, caption in figures.items():
        out += [f"### {caption}", "", f"![{caption}]({fname})", ""]
    return "\n".join(out) + "\n"


def free_run(res) -> dict:
    """{log: {channel: NRMSE}} of each log simulated from its first fit sample to its end with
    the identified parameters and structure, driven by the logged command, with no restart
    and no state correction: what the model predicts on its own (the multiple-shooting fit
    restarts every segment from the measurements, which a free run does not). The position
    of an open-loop free run drifts with any flow-gain or offset error: it integrates them."""
    import dataclasses

    from hydroarc_jax.plant import PlantConfig

    from . import dynamic_fit as dfit
    from .dynamic_stage import delayed
    from .segments import make_segments

    segs = res.diagnostics.get("segs")
    if segs is None or not res.logs:
        return {}
    model = res.fit.get("model", {})
    config = dataclasses.replace(PlantConfig(), valve_order=int(model.get("valve_order", 1)),
                                 n_substeps=int(model.get("n_substeps", PlantConfig().n_substeps)))
    prefix = int(segs.u_pre.shape[1])
    logs = delayed(res.logs, int(model.get("delay_samples", 0) or 0))
    length = max(len(lg) for lg in logs) - prefix
    contexts = [lg.context(res.params) for lg in res.logs]
    whole = make_segments(logs, contexts, length=length, prefix=prefix, min_length=1)
    pred = dfit.predict(res.params, whole, res.logs[0].Ts, config)
    out = {}
    for s in range(whole.u.shape[0]):
        lg = res.logs[int(whole.log_index[s])]
        m = int(whole.mask[s].sum())
        meas = whole.meas[s, :m]
        with np.errstate(invalid="ignore", over="ignore"):
            e = pred[s, :m] - meas
            r = np.sqrt(np.mean(e * e, axis=0))
        sd = np.std(meas, axis=0)
        out[lg.name] = {c: (float(r[i] / sd[i]) if sd[i] > 0 and np.isfinite(r[i]) else None)
                        for i, c in enumerate(("x", "p1", "p2"))}
    return out


def _file_name(name: str) -> str:
    """A log id as part of a file name (ids of logs in two folders hold a '/')."""
    return name.replace("/", "__").replace("\\", "__")


def write_report(res, out_dir) -> Path:
    """Render every figure and report.md in memory, then write them (atomic per file)."""
    out_dir = Path(out_dir)
    files: dict = {}
    captions: dict = {}
    if res.static is not None:  # no steady windows (normal-operation logs): no static stage
        files["friction.png"] = friction_figure(res)
        captions["friction.png"] = "Friction curve"
        files["flow_map.png"] = flow_figure(res)
        captions["flow_map.png"] = "Static flow maps"
    files["residuals.png"] = residual_figure(res)
    captions["residuals.png"] = "Residuals"
    for lg, sim in zip(res.logs, res.diagnostics["stitched"]):
        f = f"fit_{_file_name(lg.name)}.png"
        files[f] = log_figure(lg, sim, f"{lg.name}: measured vs simulated")
        captions[f] = f"Fit: {lg.name}"
    val = res.diagnostics.get("validation")
    if val:
        for lg, sim in zip(val["logs"], val["stitched"]):
            f = f"validation_{_file_name(lg.name)}.png"
            files[f] = log_figure(lg, sim, f"{lg.name} (held out): measured vs predicted")
            captions[f] = f"Held-out: {lg.name}"
    files["report.md"] = report_markdown(res, captions, free_run(res))
    for name, data in files.items():
        jsonfiles.write_atomic(out_dir / name, data)
    return out_dir / "report.md"
