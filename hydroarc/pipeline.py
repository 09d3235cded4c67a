"""The whole job in one call: logs -> identify -> tune -> validate -> export -> compare -> report.

:func:`run_pipeline` is what ``hydroarc pipeline`` (and ``make demo``) runs; every stage is
the same documented function a notebook user would call (:func:`identification.identify`,
:func:`tuning.tune.run_tuning`, :func:`hydroarc_jax.export.export_gains`,
:func:`hydroarc_jax.simulate.simulate`), and every stage writes into its own sub-folder:

    OUT/pipeline.toml                                 the settings the run used (--config)
    OUT/identify/params.json, report.md, figures     the identified plant
    OUT/tune/gains.json, history.csv, tuning.png,    tuned gains (validated or not)
             validation.json, checkpoint.json
    OUT/export/gains.{json,toml,h,csv}, c_controller/ only for validated gains
    OUT/report.md, OUT/compare_*.png                  the summary, tuned against the reference

Commissioning starts from the gains the machine runs (``init_gains``; default: the
controller's bundled gains, the paper's for ARC1, what an un-commissioned machine runs) and
is judged against the gains the machine runs today (``reference_gains``; default: the
start). Other starting points (``candidates``, for example the bundled tuned gains
``data/gains_arc1_tuned.json``) are tried only when named.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from hydroarc_jax import gains_files, input_limits, jsonfiles, params_verdict, plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.export import export_gains

from .pipeline_config import CONFIG_FILE, PipelineConfig

# The stages (identification, tuning, simulation: JAX; the figures: matplotlib) are imported
# by run_pipeline, not here: `hydroarc pipeline --help` reads this module's defaults.

#: The pipeline's defaults (``make demo``, ``hydroarc pipeline``): see :class:`PipelineConfig`
#: and docs/commissioning.md for why these.
DEFAULTS = PipelineConfig()

#: Held-out comparison cases of the final report: (experiment, payload kg).
REPORT_CASES = (("fast-p2p", 0.0), ("fast-p2p", 37.5), ("sine", 22.5), ("slow-p2p", 45.0))
EXPORT_FORMATS = {"json": "gains.json", "toml": "gains.toml", "c-header": "gains.h",
                  "csv": "gains.csv", "c-controller": "c_controller"}


@dataclass
class PipelineResult:
    out_dir: Path
    params_file: Path
    gains_file: Path
    validated: bool
    exported: list = field(default_factory=list)
    comparison: list = field(default_factory=list)
    timings_s: dict = field(default_factory=dict)
    report: Path | None = None
    #: why the pipeline stopped before tuning (a failed identification), else None
    stopped: str | None = None
    #: the settings the run used (also written to OUT/pipeline.toml)
    config: PipelineConfig | None = None


def _horizons(scen) -> str:
    """'fast-p2p 4 s, sine full length, ...' for the progress line."""
    def one(e):
        h = scen.horizon_for(e)
        return f"{e} {'full length' if h is None else f'{h:g} s'}"
    return ", ".join(one(e) for e in scen.experiments)


def _say(log: Callable | None, text: str):
    if log is not None:
        log(text)


def default_init(controller: str) -> str:
    """The default start of ``controller``: its bundled gains file (ARC1: the paper's gains)."""
    from hydroarc_jax.controllers.registry import controller_spec

    return str(jsonfiles.data_path(controller_spec(controller).default_gains_file))


def _gains_arg(value, controller: str, out: Path, name: str):
    """A gains argument as a path for the config: a path as is (absolute), a pytree saved
    into ``OUT/inputs/NAME.json`` first (so the written config can repeat the run)."""
    if value is None or isinstance(value, (str, Path)):
        return None if value is None else str(Path(value).resolve())
    target = out / "inputs" / f"{name}.json"
    gains_files.save_gains(target, controller, value, provenance={"source": f"in-memory {name}"})
    return str(target.resolve())


def resolve_config(config: PipelineConfig | str | Path | None = None, **overrides):
    """The settings of a run: ``config`` (a :class:`PipelineConfig`, a TOML file, or None for
    the defaults) with every ``overrides`` value that is not None put over it."""
    if isinstance(config, (str, Path)):
        config = PipelineConfig.load(config)
    cfg = config or PipelineConfig()
    kw = {k: v for k, v in overrides.items() if v is not None}
    for k in ("logs", "candidates", "tune", "experiments", "formats", "payloads_kg"):
        if k in kw and isinstance(kw[k], (str, Path)):
            kw[k] = (kw[k],)
    return dataclasses.replace(cfg, **kw)


def _key(name: str) -> str:
    """A config key as errors name it: the key and its command-line flag."""
    return f"{name} (--{name.replace('_', '-')})"


def check_config(cfg: PipelineConfig) -> None:
    """Every input a config names, read and checked before anything is computed or written
    (:class:`InputError` naming the file and field, or the config key and its flag)."""
    from tuning.acceptance import AcceptanceSpec
    from tuning.config import METHODS
    from tuning.gain_space import tunable_names

    from hydroarc_jax.controllers.registry import CONTROLLER_NAMES

    from .tune_cmd import parse_horizons

    if cfg.controller == AUTO:  # checked as ARC1's settings; ARC1-V takes the same names
        cfg = dataclasses.replace(cfg, controller=AUTO_CONTROLLERS[0])
    if cfg.controller not in CONTROLLER_NAMES:
        raise InputError(f"unknown controller {cfg.controller!r}; valid: "
                            f"{', '.join(CONTROLLER_NAMES)}, {AUTO}", field=_key("controller"))
    if cfg.method not in METHODS:
        raise InputError(f"unknown method {cfg.method!r}; valid: {', '.join(METHODS)}",
                         field=_key("method"))
    bad = [f for f in cfg.formats if f not in EXPORT_FORMATS]
    if bad:
        raise InputError(f"unknown export format(s) {bad}; valid: {', '.join(EXPORT_FORMATS)}",
                         field=_key("formats"))
    for name in ("iterations", "seeds"):
        if getattr(cfg, name) < 1:
            raise InputError(f"must be >= 1, got {getattr(cfg, name)}", field=_key(name))
    if cfg.popsize < 2:
        raise InputError(f"must be >= 2, got {cfg.popsize}", field=_key("popsize"))
    for name in ("sigma0", "horizon_s"):
        v = getattr(cfg, name)
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"must be a finite number > 0, got {v}", field=_key(name))
    unknown = [n for n in cfg.tune if n not in tunable_names(cfg.controller)]
    if unknown or not cfg.tune:
        raise InputError(f"unknown or no gain(s) {unknown} for {cfg.controller}; valid: "
                         f"{', '.join(tunable_names(cfg.controller))}", field=_key("tune"))
    parse_horizons(cfg.horizons)
    if cfg.payloads_kg:
        input_limits.check_payloads(cfg.payloads_kg, cfg.allow_payload_outside,
                                    field=_key("payloads_kg"))
    for path in (cfg.init, *cfg.candidates):
        if path is not None:
            gains_files.load_gains(path, cfg.controller)  # InputError naming the file and field
    if cfg.reference is not None:  # may be another controller's gains (the one the machine runs)
        from tuning.tune import gains_controller

        gains_files.load_gains(cfg.reference, gains_controller(cfg.reference, cfg.controller))
    AcceptanceSpec.load(cfg.accept)


#: The standstill schedule's hold rate the schedule candidate starts from (the share of Gamma
#: left while the reference stands still; controllers/arc.py: adaptation_schedule).
SCHEDULE_GAMMA_HOLD = 0.05


def start_candidates(cfg: PipelineConfig) -> list:
    """The starting points the search chooses from besides ``cfg.init``: the files of
    ``cfg.candidates``, and (``cfg.schedule_start``, when ``gamma_hold`` is tuned and the start
    runs the paper's law, ``gamma_hold`` 1) the start with the adaptation's standstill schedule
    on, ``gamma_hold`` :data:`SCHEDULE_GAMMA_HOLD`.

    Why the schedule candidate: the paper's gains limit-cycle at standstill on this arm (theta2
    banging between its projection bounds), so the start violates the standstill limits by a
    factor of 2-3; the schedule is the known remedy (docs/tuning.md), and it lies 3 units of
    log(gamma_hold) away, ten sigma0 steps, which a local search from the start spends most of
    its generations walking. Both are judged on the training batch, the better (feasible
    first) is where the search starts; the report names it."""
    from hydroarc_jax.controllers.registry import get_gain

    out = [(c, c) for c in cfg.candidates]
    if cfg.schedule_start and "gamma_hold" in cfg.tune:
        start = gains_files.load_gains(cfg.init, cfg.controller)[1]
        if float(get_gain(start, "gamma_hold")) >= 1.0:
            out.append((start._replace(gamma_hold=SCHEDULE_GAMMA_HOLD),
                        f"the start with the standstill schedule on (gamma_hold "
                        f"{SCHEDULE_GAMMA_HOLD:g})"))
    return out


def tune_stage(cfg: PipelineConfig, params, out_dir=None, *, progress: bool = True,
               devices=None):
    """The pipeline's tuning and gate (:func:`tuning.tune.run_tuning`) with the settings of
    ``cfg`` on the plant ``params`` (a params.json path, a params document with its
    ``model`` block, or a ``PlantParams``: the default structure); checkpoints into
    ``out_dir`` (None: none). ``cfg`` must be resolved (``init`` and ``payloads_kg``
    set, as :func:`run_pipeline` writes them). Returns the :class:`~tuning.tune.TuneResult`."""
    from tuning.acceptance import AcceptanceSpec
    from tuning.config import CheckpointConfig, OptimiserConfig, ScenarioConfig, ValidationConfig
    from tuning.limits import Limits
    from tuning.tune import run_tuning

    from .tune_cmd import parse_horizons

    spec = AcceptanceSpec.load(cfg.accept)
    scenarios = ScenarioConfig(experiments=cfg.experiments,
                               payloads_kg=cfg.payloads_kg or tuple(spec.scenarios.payloads_kg),
                               seeds=cfg.seeds, horizon_s=cfg.horizon_s,
                               horizons_by_experiment=parse_horizons(cfg.horizons))
    optimiser = OptimiserConfig(method=cfg.method, iterations=cfg.iterations,
                                popsize=cfg.popsize, sigma0=cfg.sigma0, seed=cfg.cma_seed,
                                tuned=cfg.tune, limits=Limits.from_acceptance(spec))
    validation = ValidationConfig(acceptance=spec, reference_gains=cfg.reference or cfg.init)
    ck = CheckpointConfig(out_dir, resume=cfg.resume) if out_dir is not None \
        else CheckpointConfig(None)
    return run_tuning(cfg.controller, params, cfg.init, scenarios, optimiser, ck, validation,
                      progress=progress, candidates=start_candidates(cfg), devices=devices)


#: ``controller="auto"``: tune each of these, keep the validated one with the better held-out
#: objective (both judged against the same reference: the ARC1 gains the machine runs).
AUTO = "auto"
AUTO_CONTROLLERS = ("arc1", "arc1v")


def arc1v_start(arc1_gains):
    """ARC1-V gains from ARC1 gains: the same ARC fields (same scaled units, same order),
    the valve step's own gains (k4, deriv_hz) at their defaults: where a machine that runs
    these ARC1 gains starts ARC1-V from."""
    from hydroarc_jax.params import ArcValveGains

    return ArcValveGains(**{k: getattr(arc1_gains, k) for k in arc1_gains._fields})


def _tune_auto(cfg: PipelineConfig, params_file, out: Path, progress: bool, log):
    """Tune every controller of :data:`AUTO_CONTROLLERS` from the machine's ARC1 gains,
    each judged against ``cfg.reference`` (ARC1 gains), each into OUT/tune/<controller>/;
    returns (the kept result, why it was kept)."""
    from tuning.tune import summary_lines, write_outputs

    results = {}
    for c in AUTO_CONTROLLERS:
        init = cfg.init
        cands = cfg.candidates
        if c != AUTO_CONTROLLERS[0]:
            start = arc1v_start(gains_files.load_gains(cfg.init, AUTO_CONTROLLERS[0])[1])
            init = str((out / "inputs" / f"{c}_start.json").resolve())
            gains_files.save_gains(init, c, start, provenance={
                "source": f"{cfg.init} (ARC1 gains; the valve step's gains at their defaults)"})
            cands = ()  # ARC1 files: not ARC1-V starts
        cfg_c = dataclasses.replace(cfg, controller=c, init=init, candidates=cands)
        _say(log, f"      {AUTO}: tuning {c} from {init}")
        r = tune_stage(cfg_c, params_file, out / "tune" / c, progress=progress)
        write_outputs(r, out / "tune" / c)
        for line in summary_lines(r):
            _say(log, f"        {c}: {line}")
        results[c] = r
    return pick_controller(results)


def pick_controller(results: dict):
    """(result, why) of :data:`AUTO`: the validated result with the lowest held-out objective;
    when none validated, the one with the fewest failed criteria (then the lowest held-out
    objective), said as such."""
    def failed(r):
        summ = (r.validation.acceptance or {}).get("summary", {}) if r.validation else {}
        return sum(s["failed"] for s in summ.values()) if summ else 10**9

    def held(r):
        return r.validation.loss_tuned if r.validation is not None else float("inf")

    desc = "; ".join(f"{c}: {'validated' if r.validated else f'not validated ({failed(r)} failed)'}"
                     f", held-out objective {held(r):.4g}" for c, r in results.items())
    ok = {c: r for c, r in results.items() if r.validated}
    if ok:
        c = min(ok, key=lambda k: held(ok[k]))
        why = (f"kept {c}, the validated controller with the lower held-out objective "
               f"(both judged against the same reference) - {desc}")
    else:
        c = min(results, key=lambda k: (failed(results[k]), held(results[k])))
        why = f"none validated; reported {c}, the one with the fewest failed criteria - {desc}"
    return results[c], why


def run_pipeline(logs: Sequence | str | Path | None = None, out_dir: str | Path | None = None,
                 controller: str | None = None, iterations: int | None = None,
                 horizon_s: float | None = None, payloads_kg: Sequence[float] | None = None,
                 seeds: int | None = None, experiments: Sequence[str] | None = None,
                 formats: Sequence[str] | None = None, resume: bool | None = None,
                 progress: bool = True, log: Callable | None = print,
                 report_cases=REPORT_CASES, *, method: str | None = None,
                 force: bool | None = None, init_gains=None, reference_gains=None,
                 candidates: Sequence | None = None, acceptance: str | Path | None = None,
                 popsize: int | None = None, sigma0: float | None = None,
                 cma_seed: int | None = None, tuned: Sequence[str] | None = None,
                 horizons: str | None = None,
                 config: PipelineConfig | str | Path | None = None) -> PipelineResult:
    """Run identification, tuning, validation (the acceptance gate), export and the final
    comparison. Every argument left None takes its value from ``config`` (a
    :class:`~hydroarc.pipeline_config.PipelineConfig` or a TOML file, ``hydroarc pipeline
    --config``), else the default (:data:`DEFAULTS`); the run writes the settings it used to
    ``OUT/pipeline.toml``, which ``config=`` reads back to repeat the run.

    Args:
      logs: CSV logs or folders (None: the bundled synthetic set in ``data/logs``).
      out_dir: where every stage writes (see the module docstring).
      controller: ``arc1``, ``arc1v``, ``arc2``, ``pid``, or ``auto`` (:data:`AUTO`: ARC1
        and ARC1-V tuned from the machine's ARC1 gains, both judged against the same ARC1
        reference, the validated one with the lower held-out objective kept; each run's
        files in ``OUT/tune/<controller>/``, the kept one's in ``OUT/tune``).
      init_gains: where the search starts (a gains.json path or a gains pytree): the gains
        the machine runs. Default: the controller's bundled gains (ARC1: the paper's).
      reference_gains: what the acceptance gate's relative criteria and the search's
        relative limits judge against (path or pytree). Default: the start.
      candidates: other starting points (paths or pytrees), for example the bundled tuned
        gains; evaluated with the start on the training batch, the search starts from the
        best (feasible first). Default: none.
      acceptance: an acceptance spec file (default: the bundled ``data/acceptance.json``);
        the training limits are derived from it (:meth:`tuning.limits.Limits.from_acceptance`).
      method, iterations, popsize, sigma0, cma_seed, tuned: the search
        (:class:`tuning.config.OptimiserConfig`; ``tuned``: the gain names tuned).
      experiments, payloads_kg, seeds, horizon_s, horizons: the training batch
        (:class:`tuning.config.ScenarioConfig`; ``horizons`` as ``hydroarc tune
        --horizons``, e.g. ``"sine=full"``).
      formats: export formats (validated gains only): json, toml, c-header, csv,
        c-controller (the generated C99 controller, a folder).
      resume: continue an interrupted tuning from its checkpoint in ``OUT/tune``.
      force: tune even when the identification verdict is ``failed`` (a warning then).
        Without it a failed identification stops the pipeline after the identify stage:
        ``OUT/identify`` and ``OUT/report.md`` say why, ``validated`` is False, ``stopped``
        holds the reason, ``gains_file`` is None (``hydroarc pipeline`` exits 1).
      config: the settings file or object the arguments above override.
    Returns a :class:`PipelineResult`; the summary is ``OUT/report.md``.
    """
    from identification import identify
    from tuning.acceptance import AcceptanceSpec
    from tuning.tune import summary_lines, write_outputs

    cfg = resolve_config(config, logs=None if logs is None else tuple(
        map(str, [logs] if isinstance(logs, (str, Path)) else logs)),
        out=None if out_dir is None else str(out_dir), controller=controller,
        iterations=iterations, horizon_s=horizon_s,
        payloads_kg=None if payloads_kg is None else tuple(payloads_kg), seeds=seeds,
        experiments=None if experiments is None else tuple(experiments),
        formats=None if formats is None else tuple(formats), resume=resume, method=method,
        force=force, accept=None if acceptance is None else str(acceptance),
        popsize=popsize, sigma0=sigma0, cma_seed=cma_seed,
        tune=None if tuned is None else tuple(tuned), horizons=horizons)
    out = Path(cfg.out)
    # "auto": the start and the reference are ARC1 gains (the machine runs ARC1)
    ctrl = AUTO_CONTROLLERS[0] if cfg.controller == AUTO else cfg.controller
    # in-memory gains are saved under OUT/inputs so that the written config names files
    repl = {"init": _gains_arg(init_gains, ctrl, out, "init_gains") or cfg.init,
            "reference": _gains_arg(reference_gains, ctrl, out, "reference_gains") or cfg.reference}
    if candidates is not None:
        repl["candidates"] = tuple(_gains_arg(c, ctrl, out, f"candidate_{i}")
                                   for i, c in enumerate(candidates))
    cfg = dataclasses.replace(cfg, **repl)
    # the defaults made explicit: the written config names every file the run read
    absolute = lambda p: str(Path(p).resolve())
    cfg = dataclasses.replace(
        cfg, init=absolute(cfg.init or default_init(ctrl)), out=absolute(cfg.out),
        logs=tuple(map(absolute, cfg.logs or (jsonfiles.data_dir() / "logs",))),
        accept=None if cfg.accept is None else absolute(cfg.accept),
        reference=None if cfg.reference is None else absolute(cfg.reference),
        candidates=tuple(map(absolute, cfg.candidates)))
    cfg = dataclasses.replace(cfg, reference=cfg.reference or cfg.init)
    check_config(cfg)

    spec = AcceptanceSpec.load(cfg.accept)
    if not cfg.payloads_kg:  # the gate's grid, written out so the config says what ran
        cfg = dataclasses.replace(cfg, payloads_kg=tuple(spec.scenarios.payloads_kg))
    jsonfiles.write_atomic(out / CONFIG_FILE, cfg.to_toml())
    logs = [Path(p) for p in cfg.logs]
    timings = {}

    # 1. identification
    t0 = time.perf_counter()
    _say(log, f"[1/4] identifying the plant from {', '.join(map(str, logs))}")
    ident = identify(logs)
    params_file = out / "identify" / "params.json"
    ident.write_report(out / "identify")
    ident.save(params_file)
    timings["identify"] = time.perf_counter() - t0
    _say(log, f"      -> {params_file} ({timings['identify']:.0f} s), verdict {ident.status}")
    # A failed identification is not tuned on (the same check as `hydroarc tune --params`):
    # stop here with the reasons, unless force.
    try:
        for w in params_verdict.check_params_status(params_file, force=cfg.force):
            _say(log, f"      warning: {w}")
    except params_verdict.FailedParamsError as e:
        result = PipelineResult(out_dir=out, params_file=params_file, gains_file=None,
                                validated=False, timings_s=timings, stopped=str(e), config=cfg)
        result.report = out / "report.md"
        jsonfiles.write_atomic(result.report, stopped_markdown(result, ident))
        _say(log, f"stopped before tuning: the identification verdict is 'failed' "
                  f"({'; '.join(ident.reasons) or 'no reasons recorded'}); see "
                  f"{out / 'identify' / 'report.md'} (--force, or run_pipeline(..., force=True), "
                  "tunes anyway)")
        return result

    # 2. tuning (+ the validation gate on held-out payloads and seeds)
    t0 = time.perf_counter()
    _say(log, f"[2/4] tuning {ctrl} on the identified plant ({cfg.method}) from "
              f"{cfg.init}: {cfg.iterations} "
              f"{'Adam steps' if cfg.method == 'adam' else 'CMA-ES generations'} over "
              f"payloads {list(cfg.payloads_kg)} kg, experiments {', '.join(cfg.experiments)} "
              f"(horizon {cfg.horizon_s:g} s; {cfg.horizons or 'no others'}), then the "
              f"acceptance gate on held-out scenarios against {cfg.reference}")
    auto_why = None
    if cfg.controller == AUTO:
        res, auto_why = _tune_auto(cfg, params_file, out, progress, log)
        ctrl = res.controller
    else:
        res = tune_stage(cfg, params_file, out / "tune", progress=progress)
    paths = write_outputs(res, out / "tune")
    gains_file = paths["gains"]
    timings["tune"] = time.perf_counter() - t0
    _say(log, f"      -> {gains_file} ({timings['tune']:.0f} s)")
    for line in summary_lines(res):
        _say(log, f"      {line}")
    if auto_why:
        _say(log, f"      {auto_why}")

    # 3. export (validated gains only: the export refuses the rest, and so does the pipeline)
    exported = []
    if res.validated:
        for fmt in cfg.formats:
            target = out / "export" / EXPORT_FORMATS[fmt]
            if fmt == "c-controller":
                from hydroarc_jax.c_controller import write_c_controller
                from hydroarc_jax.export import load_for_export

                inp = load_for_export(gains_file, params_file)
                write_c_controller(target, inp.controller, inp.gains, inp.params, Ts=inp.Ts,
                                   provenance={**inp.source, "validated": inp.validated})
            else:
                export_gains(gains_file, fmt, out=target, params_path=params_file)
            exported.append(target)
        _say(log, f"[3/4] exported {', '.join(str(p) for p in exported)}")
    else:
        _say(log, "[3/4] export skipped: the tuned gains did not pass the validation gate "
                  f"({'; '.join(res.validation.reasons) if res.validation else 'not validated'})")

    # 4. tuned against the reference gains, on the identified plant, held-out cases
    t0 = time.perf_counter()
    _say(log, "[4/4] comparing tuned and reference gains on held-out cases")
    # "initial": the gate's reference (the gains the machine runs today, maybe of another
    # controller), as the run resolved it
    ref_ctrl = res.reference_controller or ctrl
    rows, figures = compare_cases(
        params_file, {"initial": (ref_ctrl, res.reference_gains, f"{ref_ctrl} reference"),
                      "tuned": (ctrl, res.gains, f"{ctrl} tuned")},
        report_cases, out, title=f"reference vs tuned {ctrl}")
    timings["compare"] = time.perf_counter() - t0

    result = PipelineResult(out_dir=out, params_file=params_file, gains_file=gains_file,
                            validated=bool(res.validated), exported=exported, comparison=rows,
                            timings_s=timings, config=cfg)
    result.report = out / "report.md"
    truth = _synthetic_truth(logs)
    jsonfiles.write_atomic(result.report, pipeline_markdown(result, ident, res, figures, truth,
                                                            auto_why))
    _say(log, f"done: {result.report}")
    return result


def compare_cases(params_file, runs: dict, cases, out_dir=None, seed: int = 1000,
                  title: str | None = None) -> tuple:
    """The pipeline's comparison: each (experiment, payload) of ``cases`` simulated for each
    entry of ``runs`` ({label: (controller, gains, curve name)}) on the plant of
    ``params_file`` (a path or a params document) *as the tuning and the gate ran it*: its
    parameters and the structure of its model block (a second-order valve where identify
    selected one). Returns (rows, figure paths): rows ``{"experiment", "payload_kg", label:
    summary}``; with ``out_dir``, one tracking figure per case there
    (``compare_EXP_PAYLOADkg.png``, titled ``title``, default the labels joined by "vs")."""
    from hydroarc_jax.plots import save_figure, tracking_figure
    from hydroarc_jax.simulate import simulate
    from tuning.tune import truth_config

    params, _, _ = plant_files.resolve_params(params_file)
    config = truth_config(params_file)
    rows, figures = [], []
    for exp, payload in cases:
        series, row = {}, {"experiment": exp, "payload_kg": payload}
        for label, (controller, gains, name) in runs.items():
            r = simulate(controller, exp, payload, params=params, gains=gains, seed=seed,
                         config=config)
            series[name] = r.series
            row[label] = r.summary
        rows.append(row)
        if out_dir is not None:
            fig_path = Path(out_dir) / f"compare_{exp}_{payload:g}kg.png"
            what = title or " vs ".join(runs)
            save_figure(tracking_figure(series, f"{exp}, {payload:g} kg: {what}"), fig_path)
            figures.append(fig_path)
    return rows, figures


def stopped_markdown(result: PipelineResult, ident) -> str:
    """report.md of a pipeline stopped after a failed identification."""
    lines = ["# hydroarc pipeline report", "",
             "**Stopped after the identify stage: the identification verdict is `failed`**, so "
             "nothing was tuned, validated or exported (`hydroarc pipeline --force` or "
             "`run_pipeline(..., force=True)` tunes on these parameters anyway).", "",
             f"Parameters: `identify/{Path(result.params_file).name}`; fit report: "
             "`identify/report.md`.", "", "Reasons recorded in the parameter file:", ""]
    lines += [f"- {r}" for r in (ident.reasons or ["(none recorded)"])]
    lines += ["", "## Timings", ""] + [f"- {k}: {t:.0f} s" for k, t in result.timings_s.items()]
    return "\n".join(lines) + "\n"


def _synthetic_truth(logs) -> dict | None:
    """The truth parameters of synthetic logs (``truth.json`` beside them), if any."""
    items = logs if isinstance(logs, (list, tuple)) else [logs]
    for item in items:
        item = Path(item)
        cand = (item if item.is_dir() else item.parent) / "truth.json"
        if cand.is_file():
            try:
                truth = plant_files.load_params(cand)._asdict()
                truth.pop("axis")
                return truth
            except InputError:
                return None
    return None


def _pct(new, old):
    return f"{100.0 * (new / old - 1.0):+.0f} %" if old else "n/a"


def pipeline_markdown(result: PipelineResult, ident, tune_res, figures, truth=None,
                      auto_why: str | None = None) -> str:
    out = result.out_dir
    rel = lambda p: str(Path(p).relative_to(out)) if str(p).startswith(str(out)) else str(p)
    lines = ["# hydroarc pipeline report", "",
             "CSV logs -> identify -> params.json -> tune -> gains.json -> export.", ""]
    lines += ["## 1. Identified plant", "",
              f"Parameters: `{rel(result.params_file)}`; fit report: `identify/report.md`.", "",
              "| parameter | value | standard error |" + (" truth (synthetic logs) | error |" if truth else ""),
              "|---|---|---|" + ("---|---|" if truth else "")]
    se = getattr(ident, "std_errors", {}) or {}
    for name in se:
        value = getattr(ident.params, name)
        row = f"| {name} | {value:.6g} | {se[name]:.3g} |"
        if truth:
            err = 100.0 * (value / truth[name] - 1.0) if truth[name] else float("nan")
            row += f" {truth[name]:.6g} | {err:+.2f} % |"
        lines.append(row)
    from hydroarc_jax.controllers.nominal import nominal_theta

    th3 = nominal_theta(ident.params)[0]
    line = (f"\nThe controller's model compensation runs on this plant: nominal theta3 = "
            f"beta_e kq1 Sc4 / (Vh1 sqrt(Sc3)) = {th3:.5g} (theta3..6 come from the plant "
            "unless the gains file pins them: docs/gains_file.md)")
    if truth:
        import types

        line += f"; the truth's {nominal_theta(types.SimpleNamespace(**truth))[0]:.5g}"
    lines.append(line + ".")
    for w in getattr(ident, "warnings", []) or []:
        lines.append(f"\n> warning: {w}")
    from tuning.tune import summary_lines

    prov = tune_res.provenance
    lines += ["", "## 2. Tuning", "",
              f"Gains: `{rel(result.gains_file)}`; history `tune/history.csv`, figure "
              "`tune/tuning.png`, validation `tune/validation.json`; the run's settings "
              f"`{CONFIG_FILE}` (`hydroarc pipeline --config {CONFIG_FILE}` repeats it).", "",
              f"- Start (the gains the machine runs): {prov.get('initial_gains')}",
              f"- Reference (what the acceptance gate and the relative training limits judge "
              f"against): {prov.get('reference_gains')}"]
    if prov.get("candidates"):
        lines.append(f"- Candidate starts: {', '.join(prov['candidates'])}; the search "
                     f"started from {prov.get('search_start')}")
    lines += [f"- Method: {tune_res.method} ({prov.get('description', '')}), best point at "
              f"iteration {tune_res.best_iteration}", ""]
    if auto_why:
        lines += [f"Controller `{tune_res.controller}` ({AUTO}): {auto_why}", ""]
    lines += ["Three different numbers, each on its line:", ""]
    lines += [f"- {line}" for line in summary_lines(tune_res)]
    ref = tune_res.reference_gains
    from hydroarc_jax.controllers.registry import get_gain

    def ref_value(k):
        try:
            return f"{float(get_gain(ref, k)):.5g}"
        except (AttributeError, KeyError, TypeError, ValueError):
            return "–"
    lines += ["", "What the tuning changed, gain by gain (against the start and the reference):",
              "", "| gain | start | reference | tuned | tuned / start | tuned / reference |",
              "|---|---|---|---|---|---|"]
    for k in tune_res.tuned:
        st, tu, rv = tune_res.initial[k], tune_res.tuned[k], ref_value(k)
        ratio_ref = f"{tu / float(rv):.3g}" if rv != "–" and float(rv) else "–"
        lines.append(f"| {k} | {st:.5g} | {rv} | {tu:.5g} | {tu / st:.3g} | {ratio_ref} |")
    g, g0 = tune_res.constraints, tune_res.initial_constraints
    lines += ["", "<details><summary>Training limits: the margin g = statistic / limit - 1 of "
              f"each (met when g <= 0): {sum(v <= 0 for v in g.values())} of {len(g)} met by "
              "the tuned gains</summary>", "",
              "| limit | start g | tuned g |", "|---|---|---|"]
    for n, v in g.items():
        lines.append(f"| {n} | {g0.get(n, float('nan')):+.3f} | {v:+.3f} |")
    lines += ["", "The training limits sit inside the gate's: 90 % of its absolute limits, half "
              "its relative tolerances.", "", "</details>", ""]
    v = tune_res.validation
    lines += [f"**Validated: {result.validated}**", ""]
    if v is not None:
        acc = v.acceptance or {}
        lines += [f"Acceptance ({acc.get('source', '')}), held out: "
                  f"{', '.join(str(p) for p in v.settings.get('payloads_kg', []))} kg, seeds "
                  f"{v.settings.get('seeds')}, full-length experiments, valve bandwidth "
                  "perturbed as the spec lists.", "",
                  "| criterion | checked | failed |", "|---|---|---|"]
        for kind, s in sorted(acc.get("summary", {}).items()):
            lines.append(f"| {kind} | {s['checked']} | {s['failed']} |")
        lines += ["", "| experiment | mean settled max error reference -> tuned (mm) | "
                  "chatter du_rms reference -> tuned (V) | worst hold command std (V) | "
                  "worst hold p2 peak-to-peak (MPa) |", "|---|---|---|---|---|"]
        for e in v.tuned:
            a, b = v.initial[e], v.tuned[e]
            k = "mean_max_error_settled_m" if "mean_max_error_settled_m" in b else "mean_max_error_m"
            lines.append(f"| {e} | {a[k] * 1e3:.3f} -> {b[k] * 1e3:.3f} ({_pct(b[k], a[k])}) | "
                         f"{a['mean_du_rms_V']:.3f} -> {b['mean_du_rms_V']:.3f} | "
                         f"{a.get('worst_hold_u_std_V', float('nan')):.2f} -> "
                         f"{b.get('worst_hold_u_std_V', float('nan')):.2f} | "
                         f"{a.get('worst_hold_p2_pp_Pa', float('nan')) / 1e6:.2f} -> "
                         f"{b.get('worst_hold_p2_pp_Pa', float('nan')) / 1e6:.2f} |")
        if v.reasons:
            lines += ["", "Failed criteria:", ""] + [f"- {r}" for r in v.reasons]
        lines.append("")
    lines += ["## 3. Export", ""]
    if result.exported:
        lines += [f"- `{rel(p)}`" for p in result.exported]
    else:
        lines.append("Nothing exported: gains that did not pass the validation gate are not "
                     "handed to a target (use `hydroarc export --force` deliberately).")
    lines += ["", "## 4. Tuned against the reference gains (held-out cases, unseen noise "
              "seed)", "",
              "| experiment | payload | max error reference -> tuned (mm) | RMS error reference -> "
              "tuned (mm) | max abs u reference -> tuned (V) | diverged |",
              "|---|---|---|---|---|---|"]
    for r in result.comparison:
        a, b = r["initial"], r["tuned"]
        lines.append(
            f"| {r['experiment']} | {r['payload_kg']:g} kg "
            f"| {a['max_error_m']*1e3:.3f} -> {b['max_error_m']*1e3:.3f} ({_pct(b['max_error_m'], a['max_error_m'])}) "
            f"| {a['rms_error_m']*1e3:.3f} -> {b['rms_error_m']*1e3:.3f} ({_pct(b['rms_error_m'], a['rms_error_m'])}) "
            f"| {a['max_abs_u_V']:.2f} -> {b['max_abs_u_V']:.2f} "
            f"| {a['diverged']} / {b['diverged']} |")
    lines += [""] + [f"![{rel(f)}]({rel(f)})" for f in figures]
    lines += ["", "## Timings", ""] + [f"- {k}: {t:.0f} s" for k, t in result.timings_s.items()]
    return "\n".join(lines) + "\n"
