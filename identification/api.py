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
import dataclasses
import datetime
import functools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from hydroarc_jax import jsonfiles, plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.params import NUMERIC_FIELDS, PlantParams
from hydroarc_jax.plant import PlantConfig

from . import dynamic_fit as dfit
from . import uncertainty as unc
from .logs import LoadOptions, Log, load_logs
from .segments import Segments, make_segments, noise_std
from .static_fit import StaticResult, static_stage
from .windows import WindowOptions, find_windows

#: Parameters this workbench can identify (the rest of PlantParams is taken from --init).
IDENTIFIABLE = tuple(dfit.FITTABLE)
#: Smallest noise std used to weight a channel (the CSV resolution of the bundled format):
#: noise-free logs would otherwise divide by zero.
NOISE_FLOOR = np.array([1e-6, 100.0, 100.0])

#: Prior standard deviation of a parameter the logs cannot identify, relative to the plant
#: file's value, when that file carries no ``std_errors`` for it (a parameter file written by
#: ``identify`` does). Used to hold the parameter at a stated prior and to propagate that
#: uncertainty into the other parameters' intervals. Deliberately wide: "about right to a
#: factor of 1.5-2" is what a datasheet or the paper's values say about another machine.
DEFAULT_PRIOR_REL_STD = {"kq1": 0.2, "kq2": 0.2, "beta_e": 0.5, "Fc": 0.5, "Fs": 0.5, "vs": 0.5,
                         "b_v": 0.5, "valve_hz": 0.3, "valve_zeta": 0.3}
#: Absolute prior std of the parameters whose plant-file value is usually 0 (SI). Ctm 1e-13
#: m^3/(s Pa) is 0.7 cm^3/s (42 ml/min) across the piston at 70 bar: a worn piston seal.
DEFAULT_PRIOR_ABS_STD = {"valve_offset": 0.05, "Ctm": 1e-13, "Cem1": 1e-13, "Cem2": 1e-13}
COVARIANCES = ("robust", "gauss-newton", "segments", "logs")


@dataclass(frozen=True)
class VerdictThresholds:
    """Where a fit stops being ``ok`` (``warning``) or becomes ``failed``.

    residual_ratio_*: residual variance of a channel (all logs, or one log) over the noise
      variance estimated from the logs themselves; 1 when the model explains everything but
      the sensor noise. A unit slip or a wrong model shows as a ratio in the hundreds.
    factor_*: an estimate this many times above or below the plant file's value.
    whiteness_share: share of (log, channel) residual series failing the Ljung-Box test above
      which the fit is flagged as showing model mismatch.
    """

    residual_ratio_warn: float = 2.0
    residual_ratio_fail: float = 25.0
    factor_warn: float = 3.0
    factor_fail: float = 10.0
    beta_e_range: tuple = (2.0e7, 2.5e9)
    whiteness_share: float = 0.10


@dataclass(frozen=True)
class IdentifyConfig:
    """Settings of :func:`identify` (frozen; ``dataclasses.replace`` to change one).

    fix: {name: value} (or ['name=value']) held fixed; any PlantParams field.
    columns: column-name map {file column: canonical name}.
    fit_offset / fit_valve / fit_leakage: also estimate the valve null offset / the valve
      bandwidth ``valve_hz`` (default on: it is dropped, with a warning, when the logs carry
      no information on it) / the leakages Ctm, Cem1, Cem2.
    per_direction: also report one flow gain per direction from the static stage.
    dynamic: run the dynamic stage (False: static estimates only).
    segment_s, prefix_s: multiple-shooting segment length and spool warm-up, s.
    max_iter: Levenberg-Marquardt iteration limit per pass.
    max_rel_std: a parameter whose relative standard error would exceed this is not
      identifiable: it is held at its prior (the plant file's value).
    covariance: "robust" (default; see :func:`identification.uncertainty.robust_uncertainty`),
      "gauss-newton", "segments" or "logs" (cluster-robust sandwich over segments or logs).
    valve_model: "auto" (default): fit with ``plant_config``'s valve (first order), and when
      its residuals show model mismatch also fit a second-order valve (valve_zeta free) and
      keep it if it explains the logs significantly better; "config": ``plant_config`` only.
    delay_samples: a measurement delay (samples) between the command and x, p1, p2; "auto"
      (default): 0, and 1 or 2 tried when the residuals show mismatch.
    leakage_search: when the residuals still show mismatch, also try freeing the cross-port
      leakage Ctm (held at the plant file's value otherwise); kept if significant.
    carry_priors: parameters not estimated but held at the plant file's value whose prior
      uncertainty is carried into the intervals (default: the cross-port leakage Ctm, which
      the plant file sets to 0 and no steady test can tell from a flow-gain error).
    propagate_held: add the held parameters' prior uncertainty to the other intervals
      (False: the intervals are conditional on the held values, and say so).
    prior_std: {name: std} (SI) of the held parameters' priors; default: the init file's
      ``std_errors``, else :data:`DEFAULT_PRIOR_REL_STD`.
    """

    fix: Mapping | Sequence | None = None
    columns: Mapping | None = None
    fit_offset: bool = False
    fit_valve: bool = True
    fit_leakage: bool = False
    per_direction: bool = True
    dynamic: bool = True
    segment_s: float = 0.5
    prefix_s: float = 0.3
    max_iter: int = 40
    max_rel_std: float = unc.MAX_REL_STD
    covariance: str = "robust"
    valve_model: str = "auto"
    delay_samples: int | str = "auto"
    leakage_search: bool = True
    carry_priors: tuple = ("Ctm",)
    propagate_held: bool = True
    prior_std: Mapping | None = None
    plant_config: PlantConfig = PlantConfig()
    load_options: LoadOptions = LoadOptions()
    window_options: WindowOptions = WindowOptions()
    verdict: VerdictThresholds = VerdictThresholds()

    def __post_init__(self):
        # Mappings are stored as sorted tuples of pairs, so the object stays hashable.
        fixed = parse_fixes(self.fix)
        object.__setattr__(self, "fix", tuple(sorted(fixed.items())))
        if self.columns is not None and not isinstance(self.columns, tuple):
            object.__setattr__(self, "columns", tuple(dict(self.columns).items()))
        if self.prior_std is not None and not isinstance(self.prior_std, tuple):
            ps = {}
            for k, v in dict(self.prior_std).items():
                if k not in dfit.FITTABLE:
                    raise InputError(f"unknown parameter {k!r}; valid: {', '.join(dfit.FITTABLE)}",
                                     field="prior_std")
                if not (math.isfinite(float(v)) and float(v) > 0):
                    raise InputError(f"{k}: prior std must be > 0, got {v!r}", field="prior_std")
                ps[k] = float(v)
            object.__setattr__(self, "prior_std", tuple(sorted(ps.items())))
        if not self.segment_s > 0:
            raise InputError(f"must be > 0, got {self.segment_s!r}", field="segment_s")
        if not self.prefix_s > 0:
            raise InputError(f"must be > 0, got {self.prefix_s!r}", field="prefix_s")
        if int(self.max_iter) < 1:
            raise InputError(f"must be >= 1, got {self.max_iter!r}", field="max_iter")
        if self.valve_model not in ("auto", "config"):
            raise InputError(f"unknown valve_model {self.valve_model!r}; valid: auto, config",
                             field="valve_model")
        if not (self.delay_samples == "auto" or (isinstance(self.delay_samples, int)
                                                  and 0 <= self.delay_samples <= 50)):
            raise InputError(f"must be 'auto' or 0..50 samples, got {self.delay_samples!r}",
                             field="delay_samples")
        object.__setattr__(self, "carry_priors", tuple(self.carry_priors))
        bad = [n for n in self.carry_priors if n not in dfit.FITTABLE]
        if bad:
            raise InputError(f"unknown parameter(s) {bad}; valid: {', '.join(dfit.FITTABLE)}",
                             field="carry_priors")
        if self.covariance not in COVARIANCES:
            raise InputError(f"unknown covariance {self.covariance!r}; valid: {', '.join(COVARIANCES)}",
                             field="covariance")

    @property
    def fixed(self) -> dict:
        return dict(self.fix)

    @property
    def column_map(self) -> dict | None:
        return dict(self.columns) if self.columns is not None else None


@dataclass
class IdentificationResult:
    """What :func:`identify` returns.

    params: the full plant parameter set, identified fields replaced (held ones at their prior).
    std_errors: {name: standard error} of every estimated field (SI).
    intervals: {name: (low, high)} 95 % intervals of the estimated fields.
    correlation: {"names": [...], "matrix": [[...]]} of the dynamic-stage estimates.
    fit: metrics and stage records (JSON-ready; written under "fit" in params.json).
    warnings: what the user should know (identifiability, a failed stage, ...).
    status: the verdict, "ok", "warning" or "failed" (failed: do not use these parameters).
    reasons: why the status is not ok (one sentence each; empty when ok).
    held: {name: {"value", "prior_std", "source"}} parameters the logs could not identify,
      held at their prior.
    conditional_on: the parameters the intervals are conditional on (fixed by the user, or
      held without propagating their uncertainty); empty when every uncertainty is carried.
    """

    params: PlantParams
    std_errors: dict
    intervals: dict
    correlation: dict
    fit: dict
    warnings: list
    initial: PlantParams
    static: StaticResult | None
    logs: list
    windows: list
    provenance: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)  # arrays for the report (not saved)
    status: str = "ok"
    reasons: list = field(default_factory=list)
    held: dict = field(default_factory=dict)
    conditional_on: list = field(default_factory=list)

    def document(self) -> dict:
        """The params.json document: the full parameter set, std_errors, the verdict
        (``status``, ``reasons``), the selected ``model`` block (valve order), fit,
        provenance. Stages that take params (``run_tuning``, ``check_params_status``) take
        it in memory as they take the file, model block included."""
        # strict JSON: an interval or a fit statistic that is not finite becomes null
        clean = functools.partial(jsonfiles.to_jsonable, nonfinite_as_null=True)
        return plant_files.params_document(
            self.params, std_errors=self.std_errors, status=self.status,
            model=clean(self.fit.get("model", {})), reasons=list(self.reasons),
            intervals_95=clean(self.intervals), held=clean(self.held),
            conditional_on=list(self.conditional_on), fit=clean(self.fit),
            provenance=clean(self.provenance))

    def save(self, path) -> None:
        """Write params.json (atomic): :meth:`document`."""
        jsonfiles.write_atomic(path, jsonfiles.dumps(self.document()))

    def write_report(self, out_dir) -> Path:
        """report.md and its figures in ``out_dir``; returns the report path."""
        from .report import write_report

        return write_report(self, out_dir)


def parse_fixes(items) -> dict:
    """['beta_e=2.5e8', ...] or {name: value} -> {name: float}; unknown names list the valid."""
    if not items:
        return {}
    if isinstance(items, Mapping):
        pairs = list(items.items())
    else:
        pairs = []
        for it in items:
            if isinstance(it, tuple) and len(it) == 2:
                pairs.append(it)
                continue
            if "=" not in it:
                raise InputError(f"--fix {it!r} is not NAME=VALUE", field="fix")
            k, v = it.split("=", 1)
            pairs.append((k.strip(), v.strip()))
    out = {}
    for k, v in pairs:
        if k not in NUMERIC_FIELDS:
            raise InputError(f"--fix: unknown parameter {k!r}; valid names: "
                             f"{', '.join(NUMERIC_FIELDS)}", field=k)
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
        return plant_files.load_params()
    if isinstance(init, PlantParams):
        return init
    return plant_files.load_params(init)


def _init_std_errors(init) -> dict:
    """The ``std_errors`` of an init parameter file (written by identify), if any."""
    if not isinstance(init, (str, Path)):
        return {}
    try:
        doc = json.loads(Path(init).read_text())
    except (OSError, ValueError):
        return {}
    se = doc.get("std_errors") if isinstance(doc, dict) else None
    if not isinstance(se, dict):
        return {}
    out = {}
    for k, v in se.items():
        if isinstance(v, (int, float)) and math.isfinite(v) and v > 0:
            out[k] = float(v)
    return out


def _priors(names, base: PlantParams, init, cfg: IdentifyConfig) -> dict:
    """{name: (value, std, source)} the prior a parameter is held at when the logs cannot
    identify it: the plant file's value; its std from ``prior_std``, the file's
    ``std_errors``, or the default table."""
    given = dict(cfg.prior_std or ())
    from_file = _init_std_errors(init)
    out = {}
    for n in names:
        v = float(getattr(base, n))
        if n in given:
            out[n] = (v, given[n], "prior_std given")
        elif n in from_file:
            out[n] = (v, from_file[n], "std_errors of the init file")
        elif n in DEFAULT_PRIOR_REL_STD and v != 0:
            r = DEFAULT_PRIOR_REL_STD[n]
            out[n] = (v, r * abs(v), f"default prior ({r:.0%} of the plant file's value)")
        else:
            a = DEFAULT_PRIOR_ABS_STD.get(n, DEFAULT_PRIOR_REL_STD.get(n, 0.5) * max(abs(v), 1e-300))
            out[n] = (v, a, f"default prior (std {a:.3g})")
    return out


def _load(paths, params, columns, options) -> list[Log]:
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = list(paths)
    if paths and all(isinstance(p, Log) for p in paths):
        return paths
    return load_logs(paths, params, columns, options)


def _sha256(path) -> str | None:
    try:
        return jsonfiles.sha256_file(path)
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


def segment_logs(logs: Sequence[Log], params: PlantParams, segment_s: float = 0.5,
                 prefix_s: float = 0.3) -> Segments:
    """Cut logs into the fit's multiple-shooting segments (start states measured, payload and
    supply per log from its metadata, else ``params``); feed them to :func:`predict`."""
    Ts = logs[0].Ts
    L = max(20, int(round(segment_s / Ts)))
    prefix = max(1, int(round(prefix_s / Ts)))
    return make_segments(logs, [lg.context(params) for lg in logs], length=L, prefix=prefix)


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


_LEGACY = {f.name for f in dataclasses.fields(IdentifyConfig)} - {"plant_config"}


def _make_config(config, options) -> IdentifyConfig:
    """The config object from the call: an IdentifyConfig, or the old keyword list (kept
    working: ``identify(paths, fix=..., segment_s=...)``); ``config=PlantConfig(...)`` is the
    old spelling of ``plant_config``."""
    cfg = IdentifyConfig()
    if isinstance(config, IdentifyConfig):
        cfg = config
    elif isinstance(config, PlantConfig):
        options = {**options, "plant_config": config}
    elif config is not None:
        raise TypeError(f"config must be an IdentifyConfig (or a PlantConfig), got {type(config).__name__}")
    unknown = sorted(set(options) - _LEGACY - {"plant_config"})
    if unknown:
        raise TypeError(f"identify() got unknown option(s) {unknown}; valid: {', '.join(sorted(_LEGACY))}")
    return dataclasses.replace(cfg, **options) if options else cfg


def identify(paths: Sequence | str | Path, config: IdentifyConfig | None = None, *, init=None,
             validate=None, progress: Callable | None = None, **options) -> IdentificationResult:
    """Identify flow gains, bulk modulus, friction and the valve bandwidth from test logs.

    Args:
      paths: CSV files, folders of them, or already loaded :class:`Log` objects.
      config: an :class:`IdentifyConfig` (default settings if None). The old keyword
        arguments (``fix=``, ``segment_s=``, ``fit_valve=`` ...: the config's field names)
        still work and override the config's fields.
      init: initial/base parameters (a PlantParams, a params.json path, or None for the
        bundled plant); every field that is not identified is taken from it, and a parameter
        the logs cannot identify is held at its value (the prior).
      validate: held-out logs, predicted with the identified parameters (not fitted).
      progress: ``progress(iteration, cost, damping)`` after each dynamic-stage iteration.
    Raises InputError on bad input (before anything is computed). A fit that ran but cannot
    be trusted is returned with ``status == "failed"`` and its ``reasons``.
    """
    cfg = _make_config(config, options)
    fixed = cfg.fixed
    base = _resolve_init(init)
    if fixed:
        base = plant_files.params_from_dict({**base._asdict(), **fixed}, "--fix")
    logs = _load(paths, base, cfg.column_map, cfg.load_options)
    val_logs = _load(validate, base, cfg.column_map, cfg.load_options) if validate else []
    warnings: list[str] = []
    reasons: list[tuple[str, str]] = []  # (level, message)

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
    priors = _priors(names, base, init, cfg)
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
        segs = segment_logs(_delayed(logs, delay), base, cfg.segment_s, cfg.prefix_s)
    if cfg.dynamic and names:
        run = _run_dynamic(names, static_params, segs, sigma, Ts, plant_config, cfg, progress,
                           priors, logs)
        tried = [_model_row(plant_config.valve_order, delay, run)]
        run.update(names=names, config=plant_config, delay=delay, segs=segs, priors=priors)
        if run["result"] is not None and _mismatch(run, cfg):
            run = _select_model(run, tried, cfg, base, init, fixed, sigma, Ts, progress, logs)
        fit["model_selection"] = {"tried": tried, "criterion": "cost drop > 10.83 x residual "
                                  "variance (likelihood ratio, 0.1 %, per added parameter)"}
        plant_config, delay, segs, priors = run["config"], run["delay"], run["segs"], run["priors"]
        if plant_config.valve_order == 2 and cfg.plant_config.valve_order != 2:
            r2 = run["result"][0]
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
            params, std_errors, intervals, correlation, held, cond = result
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
    params = _physical(params, static_params, warnings, reasons)
    if val_logs:
        fit["validation"], diag["validation"] = _validate(val_logs, params, base, plant_config,
                                                          L, prefix, delay, Ts)
    fit["correlation"] = correlation
    fit["intervals_95"] = intervals
    fit["held"] = held
    fit["conditional_on"] = conditional
    status, reason_text = _verdict(cfg, fit, dyn_rec, params, base, std_errors, held, conditional,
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


def _run_dynamic(names, start: PlantParams, segs, sigma, Ts, plant_config, cfg, progress, priors,
                 logs, free=()) -> dict:
    """One dynamic stage (fit, uncertainty, residual checks) with a given plant structure.
    Parameters in ``cfg.carry_priors`` are held at their prior unless listed in ``free``."""
    prob = dfit.FitProblem(names, start, dfit.initial_values(names, start), segs, sigma, Ts,
                           plant_config)
    solver = dfit.Solver(prob)
    rec, theta, deltas, warn, result = _dynamic_stage(solver, prob, cfg, progress, priors, free)
    out = {"rec": rec, "warnings": warn, "result": result}
    if result is not None:
        resid = solver.residuals(theta, deltas)
        out["whiteness"] = unc.whiteness(resid, segs.mask, segs.log_index,
                                         log_names=[lg.name for lg in logs])
        out["residual_ratio"] = _residual_ratios(resid, segs, logs)
        out["pred"] = solver.predict(theta, deltas)
    else:
        out["pred"] = dfit.predict(start, segs, Ts, plant_config)
    return out


def _delayed(logs, d: int):
    """Copies of the logs with the command delayed by ``d`` samples: a measurement that lags
    the plant by d samples (the same on x, p1, p2) is what the plant gives for that command."""
    out = []
    for lg in logs:
        c = copy.copy(lg)
        c.u = np.concatenate([np.repeat(lg.u[:1], d), lg.u[:-d]]) if d else lg.u
        out.append(c)
    return out


def _model_row(order, delay, run) -> dict:
    rec = run["rec"]
    return {"valve_order": order, "delay_samples": delay, "status": rec.get("status"),
            "cost": rec.get("cost"), "residual_variance": rec.get("residual_variance"),
            "valve_hz": run["result"][0].valve_hz if run["result"] is not None else None,
            "whiteness_failing": (run.get("whiteness") or {}).get("failing")}


def _select_model(run, tried, cfg, base, init, fixed, sigma, Ts, progress, logs) -> dict:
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
        p1 = best["result"][0]
        zeta0 = float(base.valve_zeta)
        # Start where the second-order valve has the first-order one's phase lag at low
        # frequency: time constant 1/(2 pi f1) = 2 zeta / (2 pi f2).
        start = p1._replace(valve_hz=float(np.clip(2.0 * zeta0 * p1.valve_hz, 1.0, 200.0)),
                            valve_zeta=zeta0)
        conf2 = dataclasses.replace(best["config"], valve_order=2)
        names2 = best["names"] + (() if "valve_zeta" in fixed else ("valve_zeta",))
        priors2 = {**best["priors"], **_priors(("valve_zeta",), base, init, cfg)}
        cand = _run_dynamic(names2, start, best["segs"], sigma, Ts, conf2, cfg, progress,
                            priors2, logs)
        cand.update(names=names2, config=conf2, delay=best["delay"], segs=best["segs"],
                    priors=priors2)
        tried.append(_model_row(2, best["delay"], cand))
        if not better(cand, best):
            # A second start at the plant file's valve (the first-order fit's bandwidth can be
            # far below the second-order one's natural frequency, and the fit stalls between).
            start_b = p1._replace(valve_hz=float(base.valve_hz), valve_zeta=zeta0)
            cand_b = _run_dynamic(names2, start_b, best["segs"], sigma, Ts, conf2, cfg, progress,
                                  priors2, logs)
            cand_b.update(names=names2, config=conf2, delay=best["delay"], segs=best["segs"],
                          priors=priors2)
            tried.append(_model_row(2, best["delay"], cand_b))
            cand = cand_b
        if better(cand, best):
            best = cand
    if cfg.delay_samples == "auto":
        for d in (1, 2):
            if best["result"] is None:
                break
            segs_d = segment_logs(_delayed(logs, d), base, cfg.segment_s, cfg.prefix_s)
            cand = _run_dynamic(best["names"], best["result"][0], segs_d, sigma, Ts, best["config"],
                                cfg, progress, best["priors"], logs)
            cand.update(names=best["names"], config=best["config"], delay=d, segs=segs_d,
                        priors=best["priors"])
            tried.append(_model_row(best["config"].valve_order, d, cand))
            if not better(cand, best):
                break
            best = cand
    if cfg.leakage_search and best["result"] is not None and "Ctm" in best["names"] \
            and "Ctm" in cfg.carry_priors and _mismatch(best, cfg):
        # The cross-port leakage the plant file holds at 0 (spec 1.3): free it if it matters.
        names_l = best["names"]
        priors_l = best["priors"]
        cand = _run_dynamic(names_l, best["result"][0], best["segs"], sigma, Ts, best["config"],
                            cfg, progress, priors_l, logs, free=("Ctm",))
        cand.update(names=names_l, config=best["config"], delay=best["delay"], segs=best["segs"],
                    priors=priors_l)
        row = _model_row(best["config"].valve_order, best["delay"], cand)
        row["Ctm"] = cand["result"][0].Ctm if cand["result"] is not None else None
        tried.append(row)
        # Kept when significant and physically relevant (1 % of its prior std: on exact,
        # noise-free logs any nonzero value would pass the likelihood test).
        if better(cand, best) and cand["result"][0].Ctm > 0.01 * best["priors"]["Ctm"][1]:
            best = cand
    return best


def _mismatch(run: dict, cfg) -> bool:
    """Residuals well above the noise, or not white: the model misses structure."""
    th = cfg.verdict
    ratios = run["residual_ratio"]["all"].values()
    wh = run["whiteness"]
    share = wh["failing"] / wh["tested"] if wh["tested"] else 0.0
    return (any(r > th.residual_ratio_warn for r in ratios) or share > th.whiteness_share) \
        and not any(r > th.residual_ratio_fail * 40 for r in ratios)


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
        plant_files.params_from_dict(
            {**base._asdict(), **{k: float(v) for k, v in ctx.items()}}, lg.path)
    except InputError as e:
        raise InputError(f"the run's metadata or pressure columns give an impossible plant: {e}",
                         lg.path) from None


def _residual_ratios(resid, segs, logs) -> dict:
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


def _dynamic_stage(solver: dfit.Solver, prob: dfit.FitProblem, cfg: IdentifyConfig, progress,
                   priors: dict, run_free=()):
    """Identifiability check, LM fit, uncertainty. Returns (record, theta, deltas, warnings,
    (params, std_errors, intervals, correlation, held, conditional_on) or None when the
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
                "why": "not identifiable" if n in dropped else "not estimated (structural prior)"}
            for n, f in zip(names, free) if not f}
    conditional = [] if cfg.propagate_held else sorted(held)
    rec.update(status="ok", residual_variance=u.s2, dof=u.dof, n_observations=n_obs,
               n_segments=S, segment_samples=int(prob.segs.u.shape[1]), free=list(u.names),
               not_identified=dropped, covariance=u.method, interval_quantile=u.quantile,
               std_error_variants=u.variants)
    params = prob.base._replace(**values)  # held parameters are at their prior
    std = {n: float(s) for n, s in zip(u.names, u.std_errors)}
    corr = {"names": list(u.names), "matrix": u.correlation.tolist()}
    return rec, lm.theta, lm.deltas, warnings, (params, std, u.intervals(), corr, held, conditional)


def _verdict(cfg, fit, dyn, params, base, std_errors, held, conditional, reasons):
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
    status = "ok"
    if any(lvl == "failed" for lvl, _ in out):
        status = "failed"
    elif out:
        status = "warning"
    return status, [f"{lvl}: {m}" for lvl, m in out]


def _physical(params: PlantParams, fallback: PlantParams, warnings, reasons) -> PlantParams:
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
    segs = make_segments(_delayed(val_logs, delay), contexts, length=L, prefix=prefix)
    pred = dfit.predict(params, segs, Ts, plant_config)
    nrmse, rms, stitched = _per_log_metrics(val_logs, segs, pred)
    return ({"nrmse": nrmse, "rms": rms, "logs": [lg.path for lg in val_logs]},
            {"logs": val_logs, "segs": segs, "pred": pred, "stitched": stitched})
