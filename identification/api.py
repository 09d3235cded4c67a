"""``identify``: from constant-velocity logs to a plant parameter file (``hydroarc identify``).

    from identification import identify
    res = identify(["data/logs"])                 # a folder or a list of CSV files
    res.params.beta_e, res.std_errors["beta_e"], res.intervals["beta_e"]
    res.save("params.json")                      # loads with hydroarc_jax.io.load_params
    res.write_report("report/")

Pipeline: load and validate every file (the first problem raises, nothing is computed) ->
steady windows -> static stage (flow gains, friction curve) -> identifiability check ->
dynamic stage (multiple-shooting output error, Levenberg-Marquardt) -> Gauss-Newton
uncertainty -> fit metrics and, optionally, prediction of held-out logs.
"""

from __future__ import annotations

import datetime
import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from hydroarc_jax import io
from hydroarc_jax.io import InputError
from hydroarc_jax.params import PlantParams
from hydroarc_jax.plant import PlantConfig

from . import dynamic_fit as dfit
from . import uncertainty as unc
from .logs import LoadOptions, Log, load_logs
from .segments import make_segments, noise_std
from .static_fit import StaticResult, static_stage
from .windows import WindowOptions, find_windows

#: Parameters this workbench can identify (the rest of PlantParams is taken from --init).
IDENTIFIABLE = tuple(dfit.FITTABLE)
#: Smallest noise std used to weight a channel (the CSV resolution of the bundled format):
#: noise-free logs would otherwise divide by zero.
NOISE_FLOOR = np.array([1e-6, 100.0, 100.0])


@dataclass
class IdentificationResult:
    """What :func:`identify` returns.

    params: the full plant parameter set, identified fields replaced.
    std_errors: {name: standard error} of every identified field (SI).
    intervals: {name: (low, high)} 95 % intervals, value -+ 1.96 standard errors.
    correlation: {"names": [...], "matrix": [[...]]} of the dynamic-stage estimates.
    fit: metrics and stage records (JSON-ready; written under "fit" in params.json).
    warnings: what the user should know (identifiability, a failed stage, ...).
    """

    params: PlantParams
    std_errors: dict
    intervals: dict
    correlation: dict
    fit: dict
    warnings: list
    initial: PlantParams
    static: StaticResult
    logs: list
    windows: list
    provenance: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)  # arrays for the report (not saved)

    def save(self, path) -> None:
        """Write params.json (atomic): the full parameter set, std_errors, fit, provenance."""
        io.save_params(path, self.params, std_errors=self.std_errors,
                       fit=_finite(self.fit), provenance=_finite(self.provenance))

    def write_report(self, out_dir) -> Path:
        """report.md and its figures in ``out_dir``; returns the report path."""
        from .report import write_report

        return write_report(self, out_dir)


def _finite(obj):
    """JSON-safe copy: non-finite floats become None (the file never holds NaN or inf)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    return obj


def parse_fixes(items) -> dict:
    """['beta_e=2.5e8', ...] or {name: value} -> {name: float}; unknown names list the valid."""
    if not items:
        return {}
    pairs = items.items() if isinstance(items, dict) else []
    if not isinstance(items, dict):
        pairs = []
        for it in items:
            if "=" not in it:
                raise InputError(f"--fix {it!r} is not NAME=VALUE", field="fix")
            k, v = it.split("=", 1)
            pairs.append((k.strip(), v.strip()))
    out = {}
    for k, v in pairs:
        if k not in PlantParams._fields:
            raise InputError(f"--fix: unknown parameter {k!r}; valid names: "
                             f"{', '.join(PlantParams._fields)}", field=k)
        try:
            val = float(v)
        except (TypeError, ValueError):
            raise InputError(f"--fix {k}: {v!r} is not a number", field=k) from None
        if not math.isfinite(val):
            raise InputError(f"--fix {k}: {v!r} is not finite", field=k)
        out[k] = val
    return out


def _resolve_init(init) -> PlantParams:
    if init is None:
        return io.load_params()
    if isinstance(init, PlantParams):
        return init
    return io.load_params(init)


def _load(paths, params, columns, options) -> list[Log]:
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = list(paths)
    if paths and all(isinstance(p, Log) for p in paths):
        return paths
    return load_logs(paths, params, columns, options)


def _sha256(path) -> str | None:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def free_parameters(fixed, fit_offset=False, fit_valve=False, fit_leakage=False) -> tuple:
    names = list(dfit.DEFAULT_FREE)
    if fit_valve:
        names.append("valve_hz")
    if fit_offset:
        names.append("valve_offset")
    if fit_leakage:
        names += ["Ctm", "Cem1", "Cem2"]
    return tuple(n for n in names if n not in fixed)


def _per_log_metrics(logs, segs, pred):
    """NRMSE (rms error / std of the measured channel over the log) per log and channel,
    and the raw RMS in SI, from the segment predictions; also the stitched predictions."""
    stitched = [np.full((len(lg), 3), np.nan) for lg in logs]
    for s in range(segs.u.shape[0]):
        li, k0 = int(segs.log_index[s]), int(segs.start[s])
        m = int(segs.mask[s].sum())
        stitched[li][k0:k0 + m] = pred[s, :m]
    nrmse, rms = {}, {}
    for lg, sim in zip(logs, stitched):
        meas = np.stack([lg.x, lg.p1, lg.p2], axis=1)
        ok = np.all(np.isfinite(sim), axis=1)
        if not np.any(ok):
            continue
        e = sim[ok] - meas[ok]
        r = np.sqrt(np.mean(e * e, axis=0))
        sd = np.std(meas[ok], axis=0)
        nrmse[lg.name] = {c: float(r[i] / sd[i]) if sd[i] > 0 else None
                          for i, c in enumerate(("x", "p1", "p2"))}
        rms[lg.name] = {"x_m": float(r[0]), "p1_Pa": float(r[1]), "p2_Pa": float(r[2])}
    return nrmse, rms, stitched


def identify(paths: Sequence | str | Path, *, init=None, fix=None, validate=None,
             columns: dict | None = None, fit_offset: bool = False, fit_valve: bool = False,
             fit_leakage: bool = False, per_direction: bool = True, dynamic: bool = True,
             segment_s: float = 0.5, max_iter: int = 40, max_rel_std: float = unc.MAX_REL_STD,
             progress: Callable | None = None, config: PlantConfig = PlantConfig(),
             load_options: LoadOptions = LoadOptions(),
             window_options: WindowOptions = WindowOptions()) -> IdentificationResult:
    """Identify flow gains, bulk modulus and friction from constant-velocity test logs.

    Args:
      paths: CSV files, folders of them, or already loaded :class:`Log` objects.
      init: initial/base parameters (a PlantParams, a params.json path, or None for the
        bundled plant); every field that is not identified is taken from it.
      fix: {name: value} or ['name=value'] held fixed (any PlantParams field; an identified
        one is then not estimated).
      validate: held-out logs, predicted with the identified parameters (not fitted).
      columns: column-name map {file column: canonical name}.
      fit_offset / fit_valve / fit_leakage: also estimate the valve null offset / the valve
        bandwidth / the leakage coefficients (Ctm, Cem1, Cem2).
      per_direction: also report one flow gain per direction from the static stage.
      dynamic: run the dynamic stage (False: static estimates only).
      segment_s: multiple-shooting segment length, s.
      max_rel_std: a parameter whose relative standard error would exceed this is reported
        as not identifiable and held at its starting value (default 0.15).
      progress: ``progress(iteration, cost, damping)`` after each dynamic-stage iteration.
    Raises InputError on bad input (before anything is computed).
    """
    if not segment_s > 0:
        raise InputError(f"must be > 0, got {segment_s!r}", field="segment_s")
    if int(max_iter) < 1:
        raise InputError(f"must be >= 1, got {max_iter!r}", field="max_iter")
    fixed = parse_fixes(fix)
    base = _resolve_init(init)
    if fixed:
        base = io.params_from_dict({**base._asdict(), **fixed}, "--fix")
    logs = _load(paths, base, columns, load_options)
    val_logs = _load(validate, base, columns, load_options) if validate else []
    warnings: list[str] = []

    windows = [w for i, lg in enumerate(logs) for w in find_windows(lg, i, window_options)]
    if len(windows) < 2:
        raise InputError(f"found {len(windows)} steady constant-velocity window(s) in "
                         f"{len(logs)} log(s); the static stage needs at least 2 (runs that "
                         f"hold a speed for {window_options.min_window_s + 2 * window_options.settle_s + window_options.smooth_s:.2g} s or more)",
                         logs[0].path)
    contexts = [lg.context(base) for lg in logs]
    static = static_stage(logs, windows, base, contexts, config, fit_offset=fit_offset,
                          per_direction=per_direction)
    warnings += static.warnings
    static_params = static.params._replace(**{k: v for k, v in fixed.items()})
    static_se = {k: v for k, v in static.std_errors.items() if k not in fixed and math.isfinite(v)}

    names = free_parameters(fixed, fit_offset, fit_valve, fit_leakage)
    Ts = logs[0].Ts
    fit: dict = {
        "method": "static least squares on steady windows, then multiple-shooting output "
                  "error (Levenberg-Marquardt, Gauss-Newton covariance)",
        "sample_time_s": Ts,
        "n_logs": len(logs),
        "n_windows": len(windows),
        "fixed": fixed,
        "static": _static_record(static),
    }
    diag: dict = {}
    params, std_errors, intervals, correlation = static_params, dict(static_se), {}, {}
    for k, s in static_se.items():
        v = float(getattr(static_params, k))
        intervals[k] = (v - unc.Z95 * s, v + unc.Z95 * s)
    dyn_rec = {"status": "skipped"}
    L = max(20, int(round(segment_s / Ts)))
    prefix = max(1, int(round(0.3 / Ts)))
    segs = make_segments(logs, contexts, length=L, prefix=prefix)
    sigma = np.maximum(noise_std(logs), NOISE_FLOOR)
    fit["noise_std"] = {"x_m": sigma[0], "p1_Pa": sigma[1], "p2_Pa": sigma[2]}
    theta = np.zeros(len(names))
    prob = None
    if dynamic and names:
        prob = dfit.FitProblem(names, static_params, dfit.initial_values(names, static_params),
                               segs, sigma, Ts, config)
        solver = dfit.Solver(prob)
        dyn_rec, theta, deltas, extra_warn, result = _dynamic_stage(solver, prob, max_iter, progress,
                                                                      max_rel_std)
        warnings += extra_warn
        if result is not None:
            params, std_errors, intervals, correlation = result
            for k in static_se:  # keep static errors of fields the dynamic stage held
                if k not in std_errors and k not in dyn_rec.get("not_identified", {}):
                    std_errors[k] = static_se[k]
            pred = solver.predict(theta, deltas)
        else:
            pred = solver.predict(np.zeros(len(names)), np.zeros((segs.u.shape[0], 4)))
        diag["pred"] = pred
    else:
        prob = dfit.FitProblem(("kq1",), static_params, dfit.initial_values(("kq1",), static_params),
                               segs, sigma, Ts, config)
        diag["pred"] = dfit.Solver(prob).predict(np.zeros(1), np.zeros((segs.u.shape[0], 4)))
    fit["dynamic"] = dyn_rec
    if dyn_rec.get("status") == "ok" and {"Fs", "vs"} <= set(std_errors):
        # The static stage's note that it could not resolve the Stribeck term is moot now.
        warnings = [w for w in warnings if not w.startswith("static stage: no steady window")]
    diag["segs"] = segs
    nrmse, rms, stitched = _per_log_metrics(logs, segs, diag["pred"])
    fit["nrmse"] = nrmse
    fit["rms"] = rms
    diag["stitched"] = stitched

    payloads = sorted({float(c["payload_kg"]) for c in contexts})
    if len(payloads) == 1:
        # The parameters were identified at this payload; the simulator reads it from the file.
        params = params._replace(payload_kg=payloads[0])
    else:
        warnings.append(f"the logs were run at different payloads {payloads} kg; params.json keeps "
                        f"payload_kg = {base.payload_kg:g} from the initial parameters")
    fit["payload_kg"] = payloads
    params = _physical(params, static_params, warnings)
    if val_logs:
        fit["validation"], diag["validation"] = _validate(val_logs, params, base, config, L, prefix, sigma, Ts)
    fit["correlation"] = correlation
    fit["intervals_95"] = intervals
    fit["warnings"] = warnings
    provenance = {
        "tool": "hydroarc identify",
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "logs": [{"path": lg.path, "sha256": _sha256(lg.path), "samples": len(lg),
                  "synthetic": bool(lg.metadata.get("synthetic", False))} for lg in logs],
        "validation_logs": [lg.path for lg in val_logs],
        "init": str(init) if isinstance(init, (str, Path)) else ("bundled defaults" if init is None else "given"),
        "identified": sorted(std_errors),
    }
    return IdentificationResult(
        params=params, std_errors={k: float(v) for k, v in std_errors.items()},
        intervals={k: (float(a), float(b)) for k, (a, b) in intervals.items()},
        correlation=correlation, fit=fit, warnings=warnings, initial=base, static=static,
        logs=logs, windows=windows, provenance=provenance, diagnostics=diag)


_HINTS = {
    "beta_e": " (beta_e shows only in pressure transients: the logs need accelerations, "
              "decelerations or a varying valve command)",
    "vs": " (the Stribeck velocity needs runs at speeds near it, or through zero velocity)",
    "Fs": " (the static friction needs runs at speeds near the Stribeck velocity)",
}


def _dynamic_stage(solver: dfit.Solver, prob: dfit.FitProblem, max_iter, progress,
                   max_rel_std=unc.MAX_REL_STD):
    """Identifiability check, LM fit, uncertainty. Returns (record, theta, deltas, warnings,
    (params, std_errors, intervals, correlation) or None when the stage failed)."""
    names = prob.names
    S = prob.segs.u.shape[0]
    theta0, deltas0 = np.zeros(len(names)), np.zeros((S, 4))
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
    free, dropped = unc.select_identifiable(info0, np.ones(len(names), bool), prob.kinds,
                                            prob.p_init, names, max_rel_std)
    for n, rel in dropped.items():
        warnings.append(f"{n} cannot be identified from these logs (its standard error would be "
                        f"{rel:.0%} of its value); held at {getattr(prob.base, n):.6g}"
                        + _HINTS.get(n, ""))
    rec["not_identified"] = dropped
    if not np.any(free):
        rec.update(status="failed", stage="identifiability", reason="no parameter is identifiable")
        return rec, theta0, deltas0, warnings, None
    # Fit; if a parameter turns out unidentifiable at the optimum (the fit can walk into a
    # flat region, e.g. vs -> 0 switches the Stribeck term off), hold it at its starting
    # value and refit the rest. At most a few passes: each one frees nothing new.
    theta, deltas = theta0, deltas0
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
        theta, deltas = lm.theta, lm.deltas
        if not np.any(bad):
            break
        for i in np.nonzero(bad)[0]:
            dropped[names[i]] = float(rel[i])
            warnings.append(f"{names[i]} cannot be identified from these logs (at the fit's optimum "
                            f"its standard error is {rel[i]:.3g} x its value); held at "
                            f"{getattr(prob.base, names[i]):.6g} and the rest refitted"
                            + _HINTS.get(names[i], ""))
        free = free & ~bad
        theta = np.where(bad, 0.0, theta)
        if not np.any(free):
            rec.update(status="failed", stage="identifiability", reason="no parameter is identifiable")
            return rec, theta0, deltas0, warnings, None
    rec.update(iterations=total_iter, converged=lm.converged, cost_initial=cost0,
               cost=lm.cost, history=[[i, c, l] for i, c, l in lm.history])
    if not lm.converged:
        warnings.append(f"dynamic stage stopped at the iteration limit ({max_iter}) before "
                        "converging; estimates may not be final")
    u = unc.gauss_newton(info, free, dfit.physical_jacobian(lm.theta, prob),
                         np.array([values[n] for n in names]), names, lm.cost, n_obs, 4 * S)
    warnings += u.warnings()
    rec.update(status="ok", residual_variance=u.s2, dof=u.dof, n_observations=n_obs,
               n_segments=S, segment_samples=int(prob.segs.u.shape[1]), free=list(u.names),
               not_identified=dropped)
    fitted = {n: values[n] for n, f in zip(names, free) if f}
    params = prob.base._replace(**fitted)
    std = {n: float(s) for n, s in zip(u.names, u.std_errors)}
    corr = {"names": list(u.names), "matrix": u.correlation.tolist()}
    return rec, lm.theta, lm.deltas, warnings, (params, std, u.intervals(), corr)


def _physical(params: PlantParams, fallback: PlantParams, warnings) -> PlantParams:
    """Clamp what the physics forbids (a leakage fitted slightly negative, say) and check
    the result loads as a parameter file."""
    vals = params._asdict()
    for k in ("Ctm", "Cem1", "Cem2", "Fc", "Fs", "b_v"):
        if vals[k] < 0:
            warnings.append(f"{k} came out negative ({vals[k]:.3g}); set to 0")
            vals[k] = 0.0
    for k, v in vals.items():
        if not math.isfinite(float(v)):
            warnings.append(f"{k} is not finite; kept {getattr(fallback, k)}")
            vals[k] = float(getattr(fallback, k))
    return io.params_from_dict({k: float(v) for k, v in vals.items()}, "identified parameters")


def _static_record(st: StaticResult) -> dict:
    fr = st.friction
    return {
        "kq1": st.flow.kq1, "kq2": st.flow.kq2, "kq1_se": st.flow.kq1_se, "kq2_se": st.flow.kq2_se,
        "valve_offset": st.flow.valve_offset, "per_direction": st.flow.per_direction,
        "friction": {"Fc": fr.Fc, "Fs": fr.Fs, "vs": fr.vs, "b_v": fr.b_v,
                     "std_errors": fr.std_errors, "stribeck_identified": fr.stribeck_identified,
                     "rms_weighted_residual": fr.rms_residual},
        "windows": [{"log": d.log_name, "start_sample": d.window.i0, "samples": d.window.n, "v_mps": d.v,
                     "force_N": d.force, "force_se_N": d.force_se, "p1_Pa": d.p1, "p2_Pa": d.p2,
                     "u_V": d.u} for d in st.data],
    }


def _validate(val_logs, params, base, config, L, prefix, sigma, Ts):
    """Predict held-out logs: segments restart from the measured states (no state fitting)."""
    if any(abs(lg.Ts - Ts) > 1e-9 for lg in val_logs):
        raise InputError("validation logs have another sample interval than the fit logs",
                         val_logs[0].path)
    contexts = [lg.context(base) for lg in val_logs]
    segs = make_segments(val_logs, contexts, length=L, prefix=prefix)
    prob = dfit.FitProblem(("kq1",), params, np.array([params.kq1]), segs, sigma, Ts, config)
    pred = dfit.Solver(prob).predict(np.zeros(1), np.zeros((segs.u.shape[0], 4)))
    nrmse, rms, stitched = _per_log_metrics(val_logs, segs, pred)
    return ({"nrmse": nrmse, "rms": rms, "logs": [lg.path for lg in val_logs]},
            {"logs": val_logs, "segs": segs, "pred": pred, "stitched": stitched})
