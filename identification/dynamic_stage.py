"""One run of the dynamic stage: identifiability, the Levenberg-Marquardt fit, the
uncertainty and the residual checks, for one plant structure."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from hydroarc_jax.params import PlantParams

from . import dynamic_fit as dfit
from . import uncertainty as unc
from .config import IdentifyConfig


@dataclass
class DynamicEstimate:
    """What one successful dynamic stage estimates (SI, physical units).

    params: the base plant with the estimates in (held parameters at their prior).
    std_errors, intervals: of the estimated parameters only.
    correlation: {"names", "matrix"} of the estimates.
    held: {name: {"value", "prior_std", "source", "propagated", "why"}}.
    conditional_on: the held parameters the intervals are conditional on.
    """

    params: PlantParams
    std_errors: dict
    intervals: dict
    correlation: dict
    held: dict
    conditional_on: list

def run_dynamic(names, start: PlantParams, segs, sigma, Ts, plant_config, cfg, progress, priors,
                 logs, free=()) -> dict:
    """One dynamic stage (fit, uncertainty, residual checks) with a given plant structure.
    Parameters in ``cfg.carry_priors`` are held at their prior unless listed in ``free``."""
    prob = dfit.FitProblem(names, start, dfit.initial_values(names, start), segs, sigma, Ts,
                           plant_config)
    solver = dfit.Solver(prob)
    rec, theta, deltas, warn, result = run_stage(solver, prob, cfg, progress, priors, free)
    out = {"rec": rec, "warnings": warn, "result": result}
    if result is not None:
        resid = solver.residuals(theta, deltas)
        out["whiteness"] = unc.whiteness(resid, segs.mask, segs.log_index,
                                         log_names=[lg.name for lg in logs])
        out["residual_ratio"] = residual_ratios(resid, segs, logs)
        out["pred"] = solver.predict(theta, deltas)
    else:
        out["pred"] = dfit.predict(start, segs, Ts, plant_config)
    return out


def delayed(logs, d: int):
    """Copies of the logs with the command delayed by ``d`` samples: a measurement that lags
    the plant by d samples (the same on x, p1, p2) is what the plant gives for that command."""
    out = []
    for lg in logs:
        c = copy.copy(lg)
        c.u = np.concatenate([np.repeat(lg.u[:1], d), lg.u[:-d]]) if d else lg.u
        out.append(c)
    return out



def residual_ratios(resid, segs, logs) -> dict:
    """Residual variance over the noise variance, per channel (all logs) and per log."""
    m = segs.mask.astype(bool)
    chans = ("x", "p1", "p2")
    with np.errstate(invalid="ignore", over="ignore"):
        r2 = np.where(m[..., None], resid * resid, 0.0)
        tot = {c: float(r2[..., i].sum() / max(1, m.sum())) for i, c in enumerate(chans)}
        per = {}
        for li, lg in enumerate(logs):
            sel = segs.log_index == li
            n = max(1, m[sel].sum())
            per[lg.name] = {c: float(r2[sel][..., i].sum() / n) for i, c in enumerate(chans)}
    return {"all": tot, "per_log": per}


_HINTS = {
    "beta_e": " (beta_e shows only in pressure transients: the logs need accelerations, "
              "decelerations or a varying valve command)",
    "vs": " (the Stribeck velocity needs runs at speeds near it, or through zero velocity)",
    "Fs": " (the static friction needs runs at speeds near the Stribeck velocity)",
    "valve_hz": " (the valve bandwidth shows only in fast command changes: steps, reversals, "
                "the closed loop's corrections)",
    "b_v": " (viscous friction needs steady runs at several speeds)",
}


def _theta_of(prob: dfit.FitProblem, i: int, value: float) -> float:
    """theta of parameter i at a physical value (log: log(value / p_init), floored)."""
    kind, scale = prob.kinds[i]
    if kind == "log":
        v = max(value, dfit._FLOORS.get(prob.names[i], 1e-300))
        return math.log(v / prob.p_init[i])
    return (value - prob.p_init[i]) / scale


def _theta_std(prob: dfit.FitProblem, i: int, value: float, std: float) -> float:
    kind, scale = prob.kinds[i]
    if kind == "log":
        return std / max(abs(value), dfit._FLOORS.get(prob.names[i], 1e-300))
    return std / scale


def run_stage(solver: dfit.Solver, prob: dfit.FitProblem, cfg: IdentifyConfig, progress,
                   priors: dict, run_free=()):
    """Identifiability check, LM fit, uncertainty. Returns (record, theta, deltas, warnings,
    a :class:`DynamicEstimate` or None when the
    stage failed). A parameter the data cannot identify is held at its prior (the plant
    file's value), not at its starting value."""
    names = prob.names
    max_iter, max_rel_std = cfg.max_iter, cfg.max_rel_std
    S = prob.segs.u.shape[0]
    theta0, deltas0 = np.zeros(len(names)), np.zeros((S, 4))
    theta_prior = np.array([_theta_of(prob, i, priors[n][0]) for i, n in enumerate(names)])
    warnings = []
    rec: dict = {"free": list(names)}
    cost0 = solver.cost(theta0, deltas0)
    if not math.isfinite(cost0):
        bad = np.nonzero(~np.isfinite(solver.segment_costs(theta0, deltas0)))[0]
        msg = (f"dynamic stage failed before its first iteration: the simulation from the static "
               f"estimates is not finite in {bad.size} of {S} segments; kept the static estimates "
               "(flagged: beta_e and the Stribeck terms are not identified)")
        warnings.append(msg)
        rec.update(status="failed", stage="initial simulation", reason=msg)
        return rec, theta0, deltas0, warnings, None
    blk = solver.blocks(theta0, deltas0)
    info0 = dfit.reduced_information(blk, np.ones(len(names), bool))
    structural = set(cfg.carry_priors) - set(run_free or ())
    if cfg.fit_leakage:
        structural -= {"Ctm", "Cem1", "Cem2"}
    start_free = np.array([n not in structural for n in names])
    # At the starting point the information is only a guide (the static estimates can be
    # far off, and a parameter looks better or worse determined than it is at the optimum):
    # drop only what is clearly unidentifiable (twice the limit); the optimum decides the rest.
    free, dropped = unc.select_identifiable(info0, start_free, prob.kinds,
                                            prob.p_init, names, max_rel_std)

    def held_note(n, why):
        v, sd, src = priors[n]
        return (f"{n} cannot be identified from these logs ({why}); held at its prior "
                f"{v:.6g} +- {sd:.3g} ({src})" + _HINTS.get(n, ""))

    for n, rel in dropped.items():
        warnings.append(held_note(n, f"its standard error would be {rel:.0%} of its value"))
    rec["not_identified"] = dropped
    if not np.any(free):
        rec.update(status="failed", stage="identifiability", reason="no parameter is identifiable")
        return rec, theta0, deltas0, warnings, None
    # Fit; if a parameter turns out unidentifiable at the optimum (the fit can walk into a
    # flat region, e.g. vs -> 0 switches the Stribeck term off), hold it at its prior and
    # refit the rest. At most a few passes: each one frees nothing new.
    theta = np.where(free, theta0, theta_prior)
    deltas = deltas0
    rec["passes"] = 0
    total_iter = 0
    for _ in range(3):
        lm = dfit.levenberg_marquardt(solver, theta, free, max_iter=max_iter, progress=progress)
        rec["passes"] += 1
        total_iter += lm.iterations
        if lm.failure:
            msg = f"dynamic stage failed ({lm.failure}); kept the static estimates (flagged)"
            warnings.append(msg)
            rec.update(status="failed", stage="Levenberg-Marquardt", reason=msg)
            return rec, theta0, deltas0, warnings, None
        values = dfit.physical_values(lm.theta, prob)
        if not all(math.isfinite(v) for v in values.values()):
            msg = "dynamic stage diverged (non-finite estimate); kept the static estimates (flagged)"
            warnings.append(msg)
            rec.update(status="failed", stage="estimates", reason=msg)
            return rec, theta0, deltas0, warnings, None
        blk = solver.blocks(lm.theta, lm.deltas)
        info = dfit.reduced_information(blk, free)
        n_obs = int(prob.segs.mask.sum()) * 3
        s2 = lm.cost / max(1, n_obs - int(free.sum()) - 4 * S)
        rel = unc.relative_std(info, free, prob.kinds, np.array([values[n] for n in names]), s2)
        bad = free & ~(rel <= max_rel_std)
        theta, deltas = lm.theta, lm.deltas
        if not s2 <= cfg.verdict.residual_ratio_fail:
            # The model does not describe these logs at all (a unit slip, say): the verdict
            # will be "failed", and refining which parameters are identifiable is moot.
            rec["gross_mismatch"] = True
            break
        # The linearised error can be far off for a weakly determined parameter (a bulk
        # modulus with no transients to act on drifts to where the data hardly feel it and
        # looks determined there). For every log-parameter whose standard error is above the
        # warning level, check the profile: hold it at half and at twice its estimate, refit
        # everything else (initial states included); if the cost rises by less than the 95 %
        # chi-square level on either side, the data do not pin it down to a factor of two.
        for i in np.nonzero(free & ~bad)[0]:
            if prob.kinds[i][0] != "log" or not rel[i] > unc.WARN_REL_STD:
                continue
            rises = []
            for sgn in (1.0, -1.0):
                th = lm.theta.copy()
                th[i] += sgn * math.log(2.0)
                prof = dfit.levenberg_marquardt(solver, th, free & (np.arange(len(free)) != i),
                                                max_iter=15, initial_deltas=lm.deltas)
                rises.append(prof.cost - lm.cost)
            rec.setdefault("profile_checks", {})[names[i]] = rises
            if min(rises) < unc.CHI2_95 * s2:
                bad[i] = True
        if not np.any(bad):
            break
        for i in np.nonzero(bad)[0]:
            dropped[names[i]] = float(rel[i])
            warnings.append(held_note(names[i], f"at the fit's optimum its standard error is "
                                      f"{rel[i]:.3g} x its value") + "; the rest refitted")
        free = free & ~bad
        theta = np.where(bad, theta_prior, theta)
        if not np.any(free):
            rec.update(status="failed", stage="identifiability", reason="no parameter is identifiable")
            return rec, theta0, deltas0, warnings, None
    # A parameter held at its prior must be one the data do not contradict: free each held
    # one in turn from the optimum; if the cost drops by more than the 0.1 % chi-square level
    # (10.83 residual variances), the prior is wrong for these logs and holding it would bias
    # the rest (a wrong Stribeck velocity shows up as friction misfit that the bulk modulus
    # and the valve absorb): it is estimated after all, with its (wide) interval.
    if not rec.get("gross_mismatch"):
        n_obs = int(prob.segs.mask.sum()) * 3
        for n in list(dropped):
            i = names.index(n)
            s2 = lm.cost / max(1, n_obs - int(free.sum()) - 4 * S)
            trial = free.copy()
            trial[i] = True
            rel_lm = dfit.levenberg_marquardt(solver, lm.theta, trial, max_iter=max_iter,
                                              initial_deltas=lm.deltas)
            vals = dfit.physical_values(rel_lm.theta, prob)
            if rel_lm.failure or not all(math.isfinite(v) for v in vals.values()):
                continue
            drop = lm.cost - rel_lm.cost
            rec.setdefault("release_checks", {})[n] = drop
            if drop > 10.83 * s2:
                warnings[:] = [w for w in warnings if not w.startswith(f"{n} cannot be identified")]
                warnings.append(f"{n}: the data contradict its prior {priors[n][0]:.4g} (holding it "
                                f"costs {drop:.3g} in chi-square); estimated after all, poorly "
                                f"determined")
                free, lm = trial, rel_lm
                total_iter += rel_lm.iterations
                del dropped[n]
        blk = solver.blocks(lm.theta, lm.deltas)
    rec.update(iterations=total_iter, converged=lm.converged, cost_initial=cost0,
               cost=lm.cost, history=[[i, c, l] for i, c, l in lm.history])
    if not lm.converged:
        warnings.append(f"dynamic stage stopped at the iteration limit ({max_iter}) before "
                        "converging; estimates may not be final")
    values = dfit.physical_values(lm.theta, prob)
    held_mask = ~free
    prior_var = np.array([_theta_std(prob, i, priors[n][0], priors[n][1]) ** 2
                          for i, n in enumerate(names)])
    u = unc.robust_uncertainty(blk, free, held_mask if cfg.propagate_held else np.zeros_like(free),
                               prior_var, dfit.physical_jacobian(lm.theta, prob),
                               np.array([values[n] for n in names]), names, lm.cost, n_obs, 4 * S,
                               prob.segs.log_index, cfg.covariance)
    warnings += u.warnings()
    held = {n: {"value": priors[n][0], "prior_std": priors[n][1], "source": priors[n][2],
                "propagated": bool(cfg.propagate_held),
                "why": ("not identifiable" + _HINTS.get(n, "")) if n in dropped
                else "not estimated (structural prior)"}
            for n, f in zip(names, free) if not f}
    conditional = [] if cfg.propagate_held else sorted(held)
    rec.update(status="ok", residual_variance=u.s2, dof=u.dof, n_observations=n_obs,
               n_segments=S, segment_samples=int(prob.segs.u.shape[1]), free=list(u.names),
               not_identified=dropped, covariance=u.method, interval_quantile=u.quantile,
               std_error_variants=u.variants)
    params = prob.base._replace(**values)  # held parameters are at their prior
    std = {n: float(s) for n, s in zip(u.names, u.std_errors)}
    corr = {"names": list(u.names), "matrix": u.correlation.tolist()}
    return rec, lm.theta, lm.deltas, warnings, DynamicEstimate(params, std, u.intervals(), corr, held,
                                                               conditional)


