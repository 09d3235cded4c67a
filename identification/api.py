"""``identify``: from constant-velocity logs to a plant parameter file (``hydroarc identify``).

    from identification import IdentifyConfig, identify
    res = identify(["data/logs"])                 # a folder or a list of CSV files
    res = identify(["data/logs"], IdentifyConfig(segment_s=0.5, fix={"vs": 0.012}))
    res.status, res.reasons                      # "ok" | "warning" | "failed", and why
    res.params.beta_e, res.std_errors["beta_e"], res.intervals["beta_e"]
    res.save("params.json")                      # loads with hydroarc_jax.plant_files.load_params
    res.write_report("report/")

Pipeline: load and validate every file (the first problem raises, nothing is computed) ->
steady windows -> static stage (flow gains, friction curve) -> identifiability check ->
dynamic stage (multiple-shooting output error, Levenberg-Marquardt) -> uncertainty (robust
covariance, held parameters' prior uncertainty propagated) -> residual checks and the
verdict -> fit metrics and, optionally, prediction of held-out logs.
"""

from __future__ import annotations

import copy
import datetime
import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from hydroarc_jax import jsonfiles, plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.params import PlantParams
from hydroarc_jax.plant import PlantConfig

from . import dynamic_fit as dfit
from . import excitation
from . import uncertainty as unc
from .config import IDENTIFIABLE, IdentifyConfig, free_parameters, held_priors, resolve_init
from .dynamic_stage import delayed, run_dynamic
from .logs import Log, load_logs
from .result import IdentificationResult
from .segments import Segments, make_segments, noise_std, segment_logs
from .selection import mismatch, model_row, select_model
from .static_fit import StaticResult, static_stage
from .verdict import judge, physical
from .windows import find_windows

__all__ = ["IDENTIFIABLE", "identify", "predict", "segment_logs"]

#: Smallest noise std used to weight a channel (the CSV resolution of the bundled format):
#: noise-free logs would otherwise divide by zero.
NOISE_FLOOR = np.array([1e-6, 100.0, 100.0])


def _load(paths, params, columns, options, payloads=None) -> list[Log]:
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = list(paths)
    if paths and all(isinstance(p, Log) for p in paths):
        return [copy.copy(p) for p in paths]  # their ids are set here, not on the caller's
    return load_logs(paths, params, columns, options, payloads)


def _sha256(path) -> str | None:
    try:
        return jsonfiles.sha256_file(path)
    except OSError:
        return None




def predict(params: PlantParams, segments: Segments, Ts: float,
            config: PlantConfig = PlantConfig(), state_corrections=None) -> np.ndarray:
    """(S, L, 3) x, p1, p2 of every segment simulated with ``params`` from its measured start
    (plus ``state_corrections`` (S, 4) x STATE_SCALE), driven by the logged command; padding
    samples of a short last segment repeat its end. The same simulation the fit uses."""
    return dfit.predict(params, segments, Ts, config, state_corrections)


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
        with np.errstate(invalid="ignore", over="ignore"):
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


def identify(paths: Sequence | str | Path, config: IdentifyConfig | None = None, *, init=None,
             validate=None, progress: Callable | None = None) -> IdentificationResult:
    """Identify flow gains, bulk modulus, friction and the valve bandwidth from test logs.

    Args:
      paths: CSV files, folders of them, or already loaded :class:`Log` objects.
      config: an :class:`IdentifyConfig` (default settings if None).
      init: initial/base parameters (a PlantParams, a params.json path, or None for the
        bundled plant); every field that is not identified is taken from it, and a parameter
        the logs cannot identify is held at its value (the prior).
      validate: held-out logs, predicted with the identified parameters (not fitted).
      progress: ``progress(iteration, cost, damping)`` after each dynamic-stage iteration.
    Raises InputError on bad input (before anything is computed). A fit that ran but cannot
    be trusted is returned with ``status == "failed"`` and its ``reasons``.
    """
    if config is None:
        config = IdentifyConfig()
    elif not isinstance(config, IdentifyConfig):
        raise TypeError(f"config must be an IdentifyConfig, got {type(config).__name__}")
    cfg = config
    fixed = cfg.fixed
    base = resolve_init(init)
    if fixed:
        base = plant_files.params_from_dict({**base._asdict(), **fixed}, "--fix")
    payloads = dict(cfg.payloads) if cfg.payloads else None
    logs = _load(paths, base, cfg.column_map, cfg.load_options, payloads)
    val_logs = _load(validate, base, cfg.column_map, cfg.load_options) if validate else []
    warnings: list[str] = []
    reasons: list[tuple[str, str]] = []  # (level, message)
    logs, dropped = excitation.drop_duplicates(logs)
    for note in dropped:
        warnings.append(note)
        reasons.append(("warning", note))
    excitation.assign_ids(logs)
    excitation.assign_ids(val_logs)
    if cfg.covariance == "logs" and len(logs) < 2:
        raise InputError(f"the logs covariance clusters over logs and needs two or more; got "
                         f"{len(logs)} (use robust, gauss-newton or segments)", field="covariance")
    reasons += excitation.channel_reasons(logs, base)

    wopt = cfg.window_options
    windows = [w for i, lg in enumerate(logs) for w in find_windows(lg, i, wopt)]
    contexts = [lg.context(base) for lg in logs]
    for lg, ctx in zip(logs, contexts):
        _check_context(lg, ctx, base)
    need = wopt.min_window_s + 2 * wopt.settle_s + wopt.smooth_s
    static = None
    if len(windows) >= 2:
        static = static_stage(logs, windows, base, contexts, cfg.plant_config,
                              fit_offset=cfg.fit_offset, per_direction=cfg.per_direction)
        warnings += static.warnings
        static_params = _sane_start(static.params._replace(**fixed), base, fixed, warnings,
                                    static.std_errors)
        static_se = {k: v for k, v in static.std_errors.items()
                     if k not in fixed and math.isfinite(v)}
    elif not cfg.dynamic:
        raise InputError(f"found {len(windows)} steady constant-velocity window(s) in "
                         f"{len(logs)} log(s); the static stage needs at least 2 (runs that "
                         f"hold a speed for {need:.2g} s or more)", logs[0].path)
    else:
        # Normal-operation logs (point-to-point moves, sines) need not hold a speed: the
        # dynamic stage starts from the plant file's values instead.
        warnings.append(f"found {len(windows)} steady constant-velocity window(s); no static "
                        f"stage: the dynamic fit starts from the initial parameters")
        static_params, static_se = base, {}

    names = free_parameters(fixed, cfg.fit_offset, cfg.fit_valve, cfg.fit_leakage)
    if cfg.plant_config.valve_order == 2 and "valve_hz" in names and "valve_zeta" not in fixed:
        names += ("valve_zeta",)
    # Parameters held at the plant file's value whose prior uncertainty the intervals carry
    # (in the fit as held columns: their Jacobian gives the propagation).
    names += tuple(n for n in cfg.carry_priors if n not in names and n not in fixed)
    priors = held_priors(names, base, init, cfg)
    Ts = logs[0].Ts
    fit: dict = {
        "method": "static least squares on steady windows, then multiple-shooting output "
                  "error (Levenberg-Marquardt); robust (sandwich) covariance",
        "sample_time_s": Ts,
        "n_logs": len(logs),
        "n_windows": len(windows),
        "fixed": fixed,
        "static": _static_record(static) if static is not None else None,
    }
    diag: dict = {}
    params, std_errors, intervals, correlation = static_params, dict(static_se), {}, {}
    for k, s in static_se.items():
        v = float(getattr(static_params, k))
        intervals[k] = (v - unc.Z95 * s, v + unc.Z95 * s)
    dyn_rec = {"status": "skipped"}
    held: dict = {}
    conditional = sorted(fixed)
    segs = segment_logs(logs, base, cfg.segment_s, cfg.prefix_s)
    L, prefix = segs.u.shape[1], segs.u_pre.shape[1]
    sigma = np.maximum(noise_std(logs), NOISE_FLOOR)
    fit["noise_std"] = {"x_m": sigma[0], "p1_Pa": sigma[1], "p2_Pa": sigma[2]}
    plant_config = cfg.plant_config
    delay = cfg.delay_samples if isinstance(cfg.delay_samples, int) else 0
    if delay:
        segs = segment_logs(delayed(logs, delay), base, cfg.segment_s, cfg.prefix_s)
    if cfg.dynamic and names:
        run = run_dynamic(names, static_params, segs, sigma, Ts, plant_config, cfg, progress,
                           priors, logs)
        tried = [model_row(plant_config.valve_order, delay, run)]
        run.update(names=names, config=plant_config, delay=delay, segs=segs, priors=priors)
        if run["result"] is not None and mismatch(run, cfg):
            run = select_model(run, tried, cfg, base, init, fixed, sigma, Ts, progress, logs)
        fit["model_selection"] = {"tried": tried, "criterion": "cost drop > 10.83 x residual "
                                  "variance (likelihood ratio, 0.1 %, per added parameter)"}
        plant_config, delay, segs, priors = run["config"], run["delay"], run["segs"], run["priors"]
        if plant_config.valve_order == 2 and cfg.plant_config.valve_order != 2:
            r2 = run["result"].params
            warnings.append(
                f"the valve behaves as second order (f {r2.valve_hz:.3g} Hz, zeta {r2.valve_zeta:.3g}): "
                f"the parameters are those of the second-order model, so simulate them with "
                f"PlantConfig(valve_order=2) (params.json: model.valve_order)")
        if delay and not isinstance(cfg.delay_samples, int):
            warnings.append(f"the measurements lag the command by {delay} sample(s) more than the "
                            f"plant model explains (sensor or logging delay); fitted with the "
                            f"command delayed by {delay} sample(s)")
        dyn_rec, result = run["rec"], run["result"]
        warnings += run["warnings"]
        if result is not None:
            params, std_errors, intervals = result.params, result.std_errors, result.intervals
            correlation, held, cond = result.correlation, result.held, result.conditional_on
            conditional = sorted(set(conditional) | set(cond))
            for k in static_se:  # keep static errors of fields the dynamic stage held
                if k not in std_errors and k not in dyn_rec.get("not_identified", {}):
                    std_errors[k] = static_se[k]
            fit["whiteness"] = run["whiteness"]
            fit["residual_ratio"] = run["residual_ratio"]
        diag["pred"] = run["pred"]
    else:
        diag["pred"] = dfit.predict(static_params, segs, Ts, plant_config)
    fit["model"] = {"valve_order": plant_config.valve_order, "n_substeps": plant_config.n_substeps,
                    "delay_samples": delay}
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
    params = physical(params, static_params, warnings, reasons)
    if val_logs:
        fit["validation"], diag["validation"] = _validate(val_logs, params, base, plant_config,
                                                          L, prefix, delay, Ts)
    std_errors, intervals, correlation = _estimated_only(std_errors, intervals, correlation,
                                                         held, static, priors, base, fixed,
                                                         cfg.dynamic and dyn_rec.get("status") == "ok")
    # A held parameter sits at its prior in the parameter file, whatever the fit had.
    params = params._replace(**{n: float(h["value"]) for n, h in held.items()
                                if n not in fixed and float(getattr(params, n)) != float(h["value"])})
    fit["correlation"] = correlation
    fit["intervals_95"] = intervals
    fit["held"] = held
    fit["conditional_on"] = conditional
    status, reason_text = judge(cfg, fit, dyn_rec, params, base, std_errors, held, conditional,
                                   reasons)
    fit["verdict"] = {"status": status, "reasons": reason_text}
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
        logs=logs, windows=windows, provenance=provenance, diagnostics=diag,
        status=status, reasons=reason_text, held=held, conditional_on=conditional)


def _estimated_only(std_errors, intervals, correlation, held, static, priors, base, fixed,
                    dynamic_ok):
    """A standard error and an interval for estimated parameters only: a parameter held at
    its prior (by the dynamic stage, or by the static stage for want of speeds when no
    dynamic stage ran) or whose error is not finite (the data carry nothing on it) is moved
    to ``held`` (updated in place) with the reason."""
    if static is not None and not dynamic_ok:
        for n, why in static.friction.held.items():
            if n in fixed or n in held:
                continue
            v, sd, src = priors[n] if n in priors else (float(getattr(base, n)), None, "plant file")
            held[n] = {"value": v, "prior_std": sd, "source": src, "propagated": False,
                       "why": f"not identifiable ({why})"}
    for n, se in list(std_errors.items()):
        if n in held or not math.isfinite(se):
            if n not in held:
                v, sd, src = priors[n] if n in priors else (float(getattr(base, n)), None, "plant file")
                held[n] = {"value": v, "prior_std": sd, "source": src, "propagated": False,
                           "why": "not identifiable (the data carry no information on it: "
                                  "infinite standard error)"}
            del std_errors[n]
    intervals = {n: iv for n, iv in intervals.items() if n in std_errors}
    if correlation and any(n not in std_errors for n in correlation.get("names", [])):
        keep = [i for i, n in enumerate(correlation["names"]) if n in std_errors]
        m = correlation["matrix"]
        correlation = {"names": [correlation["names"][i] for i in keep],
                       "matrix": [[m[i][j] for j in keep] for i in keep]}
    return std_errors, intervals, correlation


#: A static-stage estimate further than this factor from the plant file's value is not used
#: as the dynamic stage's starting point (few or one-sided windows, as in normal-operation
#: logs, can put the friction line anywhere); the plant file's value is used instead.
START_FACTOR = 3.0


#: ... and so is one whose static standard error exceeds this share of its value (a friction
#: line through few or clustered windows: a degenerate Stribeck fit is a bad start).
START_MAX_REL_SE = 0.5


def _sane_start(static_params: PlantParams, base: PlantParams, fixed, warnings,
                static_se=None) -> PlantParams:
    repl = {}
    static_se = static_se or {}
    for n in ("kq1", "kq2", "Fc", "Fs", "vs", "b_v"):
        if n in fixed:
            continue
        v, b = float(getattr(static_params, n)), float(getattr(base, n))
        se = static_se.get(n)
        if b > 0 and not (b / START_FACTOR <= v <= b * START_FACTOR):
            why = f"is more than {START_FACTOR:g} x from the plant file's {b:.4g}"
        elif se is not None and not (math.isfinite(se) and se <= START_MAX_REL_SE * abs(v)):
            why = f"has a static standard error of {se:.3g} (more than {START_MAX_REL_SE:.0%})"
        else:
            continue
        repl[n] = b
        warnings.append(f"static stage: {n} = {v:.4g} {why}; the dynamic stage starts from the "
                        "plant file's value")
    return static_params._replace(**repl)


def _check_context(lg: Log, ctx: dict, base: PlantParams) -> None:
    """A log's payload and supply must make a valid plant (checked before any fit)."""
    try:
        plant_files.params_from_dict({**base._asdict(), **{k: float(v) for k, v in ctx.items()}}, lg.path)
    except InputError as e:
        raise InputError(f"the run's metadata or pressure columns give an impossible plant: {e}",
                         lg.path) from None


def _static_record(st: StaticResult | None) -> dict | None:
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


def _validate(val_logs, params, base, plant_config, L, prefix, delay, Ts):
    """Predict held-out logs: segments restart from the measured states (no state fitting),
    with the structure (valve order, measurement delay) the fit selected."""
    if any(abs(lg.Ts - Ts) > 1e-9 for lg in val_logs):
        raise InputError("validation logs have another sample interval than the fit logs",
                         val_logs[0].path)
    contexts = [lg.context(base) for lg in val_logs]
    segs = make_segments(delayed(val_logs, delay), contexts, length=L, prefix=prefix)
    pred = dfit.predict(params, segs, Ts, plant_config)
    nrmse, rms, stitched = _per_log_metrics(val_logs, segs, pred)
    return ({"nrmse": nrmse, "rms": rms, "logs": [lg.path for lg in val_logs]},
            {"logs": val_logs, "segs": segs, "pred": pred, "stitched": stitched})
