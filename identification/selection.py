"""Model selection: the greedy structure search (second-order valve, measurement delay,
cross-port leakage) run when the first fit's residuals show mismatch."""

from __future__ import annotations

import dataclasses

import numpy as np

from .config import held_priors
from .dynamic_stage import delayed, run_dynamic
from .segments import segment_logs

def model_row(order, delay, run) -> dict:
    rec = run["rec"]
    return {"valve_order": order, "delay_samples": delay, "status": rec.get("status"),
            "cost": rec.get("cost"), "residual_variance": rec.get("residual_variance"),
            "valve_hz": run["result"].params.valve_hz if run["result"] is not None else None,
            "whiteness_failing": (run.get("whiteness") or {}).get("failing")}


def select_model(run, tried, cfg, base, init, fixed, sigma, Ts, progress, logs) -> dict:
    """Greedy structure search when the residuals show mismatch: a second-order valve, then a
    measurement delay of 1, 2 samples, then a free cross-port leakage; a candidate is kept
    when it lowers the cost by more than the 0.1 % likelihood-ratio level (10.83 residual
    variances per added parameter)."""
    def better(new, old):
        if new["result"] is None or old["result"] is None:
            return new["result"] is not None
        return new["rec"]["cost"] < old["rec"]["cost"] - 10.83 * new["rec"]["residual_variance"]

    best = run
    if cfg.valve_model == "auto" and best["config"].valve_order == 1 and "valve_hz" in best["names"]:
        p1 = best["result"].params
        zeta0 = float(base.valve_zeta)
        # Start where the second-order valve has the first-order one's phase lag at low
        # frequency: time constant 1/(2 pi f1) = 2 zeta / (2 pi f2).
        start = p1._replace(valve_hz=float(np.clip(2.0 * zeta0 * p1.valve_hz, 1.0, 200.0)),
                            valve_zeta=zeta0)
        conf2 = dataclasses.replace(best["config"], valve_order=2)
        names2 = best["names"] + (() if "valve_zeta" in fixed else ("valve_zeta",))
        priors2 = {**best["priors"], **held_priors(("valve_zeta",), base, init, cfg)}
        cand = run_dynamic(names2, start, best["segs"], sigma, Ts, conf2, cfg, progress,
                            priors2, logs)
        cand.update(names=names2, config=conf2, delay=best["delay"], segs=best["segs"],
                    priors=priors2)
        tried.append(model_row(2, best["delay"], cand))
        if not better(cand, best):
            # A second start at the plant file's valve (the first-order fit's bandwidth can be
            # far below the second-order one's natural frequency, and the fit stalls between).
            start_b = p1._replace(valve_hz=float(base.valve_hz), valve_zeta=zeta0)
            cand_b = run_dynamic(names2, start_b, best["segs"], sigma, Ts, conf2, cfg, progress,
                                  priors2, logs)
            cand_b.update(names=names2, config=conf2, delay=best["delay"], segs=best["segs"],
                          priors=priors2)
            tried.append(model_row(2, best["delay"], cand_b))
            cand = cand_b
        if better(cand, best):
            best = cand
    if cfg.delay_samples == "auto":
        for d in (1, 2):
            if best["result"] is None:
                break
            segs_d = segment_logs(delayed(logs, d), base, cfg.segment_s, cfg.prefix_s)
            cand = run_dynamic(best["names"], best["result"].params, segs_d, sigma, Ts, best["config"],
                                cfg, progress, best["priors"], logs)
            cand.update(names=best["names"], config=best["config"], delay=d, segs=segs_d,
                        priors=best["priors"])
            tried.append(model_row(best["config"].valve_order, d, cand))
            if not better(cand, best):
                break
            best = cand
    if cfg.leakage_search and best["result"] is not None and "Ctm" in best["names"] \
            and "Ctm" in cfg.carry_priors and mismatch(best, cfg):
        # The cross-port leakage the plant file holds at 0 (spec 1.3): free it if it matters.
        names_l = best["names"]
        priors_l = best["priors"]
        cand = run_dynamic(names_l, best["result"].params, best["segs"], sigma, Ts, best["config"],
                            cfg, progress, priors_l, logs, free=("Ctm",))
        cand.update(names=names_l, config=best["config"], delay=best["delay"], segs=best["segs"],
                    priors=priors_l)
        row = model_row(best["config"].valve_order, best["delay"], cand)
        row["Ctm"] = cand["result"].params.Ctm if cand["result"] is not None else None
        tried.append(row)
        # Kept when significant and physically relevant (1 % of its prior std: on exact,
        # noise-free logs any nonzero value would pass the likelihood test).
        if better(cand, best) and cand["result"].params.Ctm > 0.01 * best["priors"]["Ctm"][1]:
            best = cand
    return best


def mismatch(run: dict, cfg) -> bool:
    """Residuals well above the noise, or not white: the model misses structure."""
    th = cfg.verdict
    ratios = run["residual_ratio"]["all"].values()
    wh = run["whiteness"]
    share = wh["failing"] / wh["tested"] if wh["tested"] else 0.0
    return (any(r > th.residual_ratio_warn for r in ratios) or share > th.whiteness_share) \
        and not any(r > th.residual_ratio_fail * 40 for r in ratios)


