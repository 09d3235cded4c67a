"""The verdict of an identification (ok / warning / failed, a sentence per reason) and the
physical clamps applied to the estimates before it."""

from __future__ import annotations

import math

from hydroarc_jax import plant_files
from hydroarc_jax.params import PlantParams

from . import dynamic_fit as dfit
from .config import free_parameters

def judge(cfg, fit, dyn, params, base, std_errors, held, conditional, reasons):
    """``ok`` / ``warning`` / ``failed`` and the reasons (a sentence each)."""
    th = cfg.verdict
    out = list(reasons)
    status_dyn = dyn.get("status")
    if status_dyn == "failed":
        out.append(("failed", f"the dynamic stage failed ({dyn.get('stage', '')}): "
                              f"{dyn.get('reason', '')}"))
    elif status_dyn == "skipped":
        out.append(("warning", "dynamic stage skipped: the static estimates were not checked "
                               "against the transients, and beta_e is not identified"))
    if status_dyn == "ok":
        if not dyn.get("converged", True):
            out.append(("warning", "the fit stopped at its iteration limit before converging"))
        ratios = fit.get("residual_ratio", {})
        for c, r in ratios.get("all", {}).items():
            if not math.isfinite(r) or r > th.residual_ratio_fail:
                out.append(("failed", f"{c} residuals are {math.sqrt(r) if math.isfinite(r) else float('inf'):.3g} "
                                      f"x the sensor noise estimated from the logs (variance ratio "
                                      f"{r:.3g}): the model does not describe these logs; check the "
                                      f"units of the columns (for instance pressures in bar or "
                                      f"positions in mm under plain names) and the payload"))
            elif r > th.residual_ratio_warn:
                out.append(("warning", f"{c} residual variance is {r:.3g} x the sensor noise: the "
                                       f"model leaves structure unexplained (intervals use the "
                                       f"robust covariance)"))
        bad_logs = [(name, c, r) for name, d in ratios.get("per_log", {}).items()
                    for c, r in d.items() if not math.isfinite(r) or r > th.residual_ratio_fail]
        if bad_logs and not any(lvl == "failed" and "residuals are" in m for lvl, m in out):
            names = ", ".join(f"{n} ({c}: {r:.3g})" for n, c, r in bad_logs[:5])
            out.append(("failed", f"residual variance far above the noise in {len(bad_logs)} "
                                  f"log/channel(s): {names}"))
        wh = fit.get("whiteness")
        if wh and wh["tested"]:
            share = wh["failing"] / wh["tested"]
            if share > th.whiteness_share:
                out.append(("warning", f"residuals are not white in {wh['failing']} of "
                                       f"{wh['tested']} log/channel series (Ljung-Box, "
                                       f"{wh['lags']} lags, p < {wh['p_threshold']:g}): model "
                                       f"mismatch; intervals use the robust covariance"))
    for n in std_errors:
        if n not in dfit.FITTABLE or dfit.FITTABLE[n][0] != "log":
            continue
        v, b = float(getattr(params, n)), float(getattr(base, n))
        if not (v > 0 and b > 0):
            continue
        f = max(v / b, b / v)
        if f > th.factor_fail:
            out.append(("failed", f"{n} = {v:.4g} is {f:.3g} x away from the plant file's "
                                  f"{b:.4g} (at the plausibility bound of x{th.factor_fail:g}): "
                                  f"check the units and the payload of the logs"))
        elif f > th.factor_warn:
            out.append(("warning", f"{n} = {v:.4g} is {f:.3g} x away from the plant file's {b:.4g}"))
    model = fit.get("model", {})
    if model.get("valve_order") == 2 and cfg.plant_config.valve_order != 2:
        rows = {(r["valve_order"], r["delay_samples"]): r for r in fit["model_selection"]["tried"]}
        r1 = rows.get((1, 0), {})
        out.append(("warning", f"the logs show a second-order valve (residual variance "
                               f"{r1.get('residual_variance', float('nan')):.3g} with the "
                               f"first-order one): simulate these parameters with valve_order = 2 "
                               f"(params.json: model.valve_order); the first-order equivalent "
                               f"bandwidth is {r1.get('valve_hz') or float('nan'):.3g} Hz"))
    if "Ctm" in std_errors and "Ctm" not in free_parameters({}, cfg.fit_offset, cfg.fit_valve,
                                                           cfg.fit_leakage):
        out.append(("warning", f"the logs show a cross-port leakage Ctm = {params.Ctm:.3g} "
                               f"m^3/(s Pa) that the plant file holds at {base.Ctm:g}; fitted"))
    if model.get("delay_samples") and cfg.delay_samples == "auto":
        out.append(("warning", f"the measurements lag the command by {model['delay_samples']} "
                               f"sample(s) (sensor or logging delay), fitted as such"))
    lo, hi = th.beta_e_range
    if "beta_e" in std_errors and not lo <= params.beta_e <= hi:
        out.append(("failed", f"beta_e = {params.beta_e:.3g} Pa is outside the physical range "
                              f"[{lo:.3g}, {hi:.3g}] Pa"))
    if conditional and held and not held.get(next(iter(held)), {}).get("propagated", True):
        out.append(("warning", f"intervals are conditional on the held values of "
                               f"{', '.join(sorted(held))}"))
    guessed = [(n, h) for n, h in held.items() if str(h.get("why", "")).startswith("not identifiable")]
    if guessed:
        out.append(("warning", "not estimated, held at the prior (no standard error, no "
                               "interval): " + "; ".join(f"{n} = {h['value']:.4g}, {h['why']}"
                                                         for n, h in guessed)))
    if fit.get("n_logs") == 1 and status_dyn == "ok":
        out.append(("warning", "one log: the spread of the estimates between runs cannot be seen, "
                               "so the intervals rest on the segments of this run alone; add runs "
                               "at other speeds and in the other direction"))
    status = "ok"
    if any(lvl == "failed" for lvl, _ in out):
        status = "failed"
    elif out:
        status = "warning"
    return status, [f"{lvl}: {m}" for lvl, m in out]


def physical(params: PlantParams, fallback: PlantParams, warnings, reasons) -> PlantParams:
    """Clamp what the physics forbids (a leakage fitted slightly negative, say) and check
    the result loads as a parameter file. A clamped value is at its bound: a verdict reason."""
    vals = params._asdict()
    axis = vals.pop("axis")  # structure, not a fitted number
    for k in ("Ctm", "Cem1", "Cem2", "Fc", "Fs", "b_v"):
        if vals[k] < 0:
            warnings.append(f"{k} came out negative ({vals[k]:.3g}); set to 0")
            reasons.append(("warning", f"{k} came out negative ({vals[k]:.3g}) and was set to 0 "
                                       "(at its bound)"))
            vals[k] = 0.0
    for k, v in vals.items():
        if not math.isfinite(float(v)):
            warnings.append(f"{k} is not finite; kept {getattr(fallback, k)}")
            vals[k] = float(getattr(fallback, k))
    return plant_files.params_from_dict({k: float(v) for k, v in vals.items()},
                                        "identified parameters", axis)


