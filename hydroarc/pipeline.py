"""The whole job in one call: logs -> identify -> tune -> validate -> export -> compare -> report.

:func:`run_pipeline` is what ``hydroarc pipeline`` (and ``make demo``) runs on the bundled
synthetic logs; every stage is the same documented function a notebook user would call
(:func:`identification.identify`, :func:`tuning.tune.run_tuning`, :func:`hydroarc_jax.export.export_gains`,
:func:`hydroarc_jax.simulate.simulate`), and every stage writes into its own sub-folder:

    OUT/identify/params.json, report.md, figures     the identified plant
    OUT/tune/gains.json, history.csv, tuning.png,    tuned gains (validated or not)
             validation.json, checkpoint.json
    OUT/export/gains.{json,toml,h,csv}                only for validated gains
    OUT/report.md, OUT/compare_*.png                  the summary, tuned against the paper's gains
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from hydroarc_jax import io
from hydroarc_jax.export import export_gains
from tuning.config import CheckpointConfig, OptimiserConfig, ScenarioConfig, ValidationConfig

# The stages (identification, tuning, simulation: JAX; the figures: matplotlib) are imported
# by run_pipeline, not here: `hydroarc pipeline --help` reads this module's defaults.

#: The demo's tuning (``make demo``): CMA-ES on the default training batch (fast-p2p and
#: slow-p2p, 4 s each: every move and its standstill; the sine at its full 16 s, because
#: the adaptation's slow drift on a long sine shows only after its first period; at
#: 0/15/30/45 kg, the valve at -30/0/+30 %, one seed), the ARC gains, adaptation rates,
#: the standstill schedule and the z3 weight of the adaptation function (w3) tuned. A local
#: re-tuning (sigma0 0.05 in log space: steps of ~5 %) from the bundled tuned gains
#: (DEMO_START_FILES): from the paper's gains, the same search on the identified plant
#: (sigma0 0.3, 40-60 generations; a population of 16, stricter limits, a second seed or
#: 7.5 kg in the batch) ended 2-4 held-out criteria short in each of 7 runs (README).
DEMO_SCENARIOS = ScenarioConfig(horizons_by_experiment={"sine": None})
DEMO_OPTIMISER = OptimiserConfig(
    method="cma", iterations=30, sigma0=0.05,
    tuned=("kp", "k2s", "k3s", "gamma1", "gamma2", "gamma_hold", "v_adapt", "w3"))

#: Where the demo's search starts: ARC1 from the bundled tuned gains (data/gains_arc1_tuned.json:
#: the same search on the bundled default plant, from the paper's gains with the adaptation's
#: standstill schedule on; validated there against the paper's gains; see its provenance),
#: re-tuned here on the identified plant. Other ARC controllers start from their bundled gains
#: with the schedule switched on (``gamma_hold``, see controllers/arc.py: adaptation_schedule).
DEMO_START_FILES = {"arc1": "gains_arc1_tuned.json"}
DEMO_GAMMA_HOLD = 0.05


def demo_start_gains(controller: str):
    """(start gains, reference gains file) of the pipeline's tuning for ``controller``.

    The reference - what the acceptance gate's relative criteria and the search's relative
    limits compare with - is the bundled gains file of the controller as it is (the paper's
    gains: what the machine runs before commissioning), never the start.
    """
    from hydroarc_jax.controllers.registry import controller_spec

    ref = io.data_path(controller_spec(controller).default_gains_file)
    if controller in DEMO_START_FILES:  # a path: the provenance names the file
        return io.data_path(DEMO_START_FILES[controller]), ref
    gains = io.load_gains(ref, controller)[1]
    if "gamma_hold" in controller_spec(controller).default_tuned:
        return gains._replace(gamma_hold=DEMO_GAMMA_HOLD), ref
    return gains, ref


#: Held-out comparison cases of the final report: (experiment, payload kg).
REPORT_CASES = (("fast-p2p", 0.0), ("fast-p2p", 37.5), ("sine", 22.5), ("slow-p2p", 45.0))
EXPORT_FORMATS = {"json": "gains.json", "toml": "gains.toml", "c-header": "gains.h", "csv": "gains.csv"}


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


def _horizons(scen: ScenarioConfig) -> str:
    """'fast-p2p 4 s, sine full length, ...' for the progress line."""
    def one(e):
        h = scen.horizon_for(e)
        return f"{e} {'full length' if h is None else f'{h:g} s'}"
    return ", ".join(one(e) for e in scen.experiments)


def _say(log: Callable | None, text: str):
    if log is not None:
        log(text)


def run_pipeline(logs: Sequence | str | Path | None = None, out_dir: str | Path = "out/pipeline",
                 controller: str = "arc1", iterations: int | None = None,
                 horizon_s: float | None = None, payloads_kg: Sequence[float] | None = None,
                 seeds: int | None = None, experiments: Sequence[str] | None = None,
                 formats: Sequence[str] = ("json", "toml", "c-header"), resume: bool = False,
                 progress: bool = True, log: Callable | None = print,
                 report_cases=REPORT_CASES, *, method: str | None = None,
                 scenarios: ScenarioConfig = DEMO_SCENARIOS,
                 optimiser: OptimiserConfig = DEMO_OPTIMISER,
                 validation: ValidationConfig = ValidationConfig(),
                 force: bool = False) -> PipelineResult:
    """Run identification, tuning, validation (the acceptance gate), export and the final
    comparison.

    Args:
      logs: CSV logs or folders (None: the bundled synthetic set in ``data/logs``).
      out_dir: where every stage writes (see the module docstring).
      scenarios, optimiser, validation: the tuning (:func:`tuning.tune.run_tuning`; defaults
        :data:`DEMO_SCENARIOS`, :data:`DEMO_OPTIMISER`, the bundled acceptance spec).
      iterations, horizon_s, payloads_kg, seeds, experiments, method: shortcuts that
        override those fields when given.
      formats: export formats (validated gains only).
      resume: continue an interrupted tuning from its checkpoint in ``OUT/tune``.
      force: tune even when the identification verdict is ``failed`` (a warning then).
        Without it a failed identification stops the pipeline after the identify stage:
        ``OUT/identify`` and ``OUT/report.md`` say why, ``validated`` is False, ``stopped``
        holds the reason, ``gains_file`` is None (``hydroarc pipeline`` exits 1).
    Returns a :class:`PipelineResult`; the summary is ``OUT/report.md``.
    """
    from hydroarc_jax.plots import save_figure, tracking_figure
    from hydroarc_jax.simulate import simulate
    from identification import identify
    from tuning.tune import run_tuning, write_outputs

    scen_kw = {k: v for k, v in (("horizon_s", horizon_s), ("seeds", seeds),
                                 ("payloads_kg", None if payloads_kg is None else tuple(payloads_kg)),
                                 ("experiments", None if experiments is None else tuple(experiments)))
               if v is not None}
    scenarios = dataclasses.replace(scenarios, **scen_kw)
    opt_kw = {k: v for k, v in (("iterations", iterations), ("method", method)) if v is not None}
    optimiser = dataclasses.replace(optimiser, **opt_kw)
    out = Path(out_dir)
    logs = [io.data_dir() / "logs"] if logs is None else logs
    timings = {}

    # 1. identification
    t0 = time.perf_counter()
    _say(log, f"[1/4] identifying the plant from {', '.join(map(str, logs)) if isinstance(logs, (list, tuple)) else logs}")
    ident = identify(logs)
    params_file = out / "identify" / "params.json"
    ident.write_report(out / "identify")
    ident.save(params_file)
    timings["identify"] = time.perf_counter() - t0
    _say(log, f"      -> {params_file} ({timings['identify']:.0f} s), verdict {ident.status}")
    # A failed identification is not tuned on (the same check as `hydroarc tune --params`):
    # stop here with the reasons, unless force.
    try:
        for w in io.check_params_status(params_file, force=force):
            _say(log, f"      warning: {w}")
    except io.FailedParamsError as e:
        result = PipelineResult(out_dir=out, params_file=params_file, gains_file=None,
                                validated=False, timings_s=timings, stopped=str(e))
        result.report = out / "report.md"
        io.write_atomic(result.report, stopped_markdown(result, ident))
        _say(log, f"stopped before tuning: the identification verdict is 'failed' "
                  f"({'; '.join(ident.reasons) or 'no reasons recorded'}); see "
                  f"{out / 'identify' / 'report.md'} (--force, or run_pipeline(..., force=True), "
                  "tunes anyway)")
        return result

    # 2. tuning (+ the validation gate on held-out payloads and seeds)
    t0 = time.perf_counter()
    unit = "Adam steps" if optimiser.method == "adam" else "CMA-ES generations"
    _say(log, f"[2/4] tuning {controller} on the identified plant ({optimiser.method}): "
              f"{optimiser.iterations} {unit} over payloads {list(scenarios.payloads_kg)} kg, "
              f"experiments {_horizons(scenarios)}, then "
              "the acceptance gate on held-out scenarios")
    start, reference = demo_start_gains(controller)
    if validation.reference_gains is None:
        validation = dataclasses.replace(validation, reference_gains=reference)
    res = run_tuning(controller, params_file, start, scenarios, optimiser,
                     CheckpointConfig(out / "tune", resume=resume), validation,
                     progress=progress)
    paths = write_outputs(res, out / "tune")
    gains_file = paths["gains"]
    timings["tune"] = time.perf_counter() - t0
    # the objective alone can rise when the search trades it for the limits (an infeasible
    # start): say which, with the largest training constraint g (> 0: a limit exceeded)
    g_max = max(res.constraints.values(), default=0.0)
    _say(log, f"      -> {gains_file}: training objective {res.initial_loss:.4g} -> "
              f"{res.final_loss:.4g}, largest training constraint g {g_max:+.3f} "
              f"({'feasible' if res.feasible else 'infeasible'}), validated: {res.validated} "
              f"({timings['tune']:.0f} s)")

    # 3. export (validated gains only: the export refuses the rest, and so does the pipeline)
    exported = []
    if res.validated:
        for fmt in formats:
            target = out / "export" / EXPORT_FORMATS[fmt]
            export_gains(gains_file, fmt, out=target, params_path=params_file)
            exported.append(target)
        _say(log, f"[3/4] exported {', '.join(str(p) for p in exported)}")
    else:
        _say(log, "[3/4] export skipped: the tuned gains did not pass the validation gate "
                  f"({'; '.join(res.validation.reasons) if res.validation else 'not validated'})")

    # 4. tuned against the paper's gains, on the identified plant, held-out cases
    t0 = time.perf_counter()
    _say(log, "[4/4] comparing tuned and reference gains on held-out cases")
    params = io.load_params(params_file)
    ref_gains = res.reference_gains  # what the gate judged against, as the run resolved it
    rows, figures = [], []
    for exp, payload in report_cases:
        runs, row = {}, {"experiment": exp, "payload_kg": payload}
        # "initial": the gate's reference (the bundled gains the machine runs today)
        for label, gains in (("initial", ref_gains), ("tuned", res.gains)):
            r = simulate(controller, exp, payload, params=params, gains=gains, seed=1000)
            runs[f"{controller} {label}"] = r.series
            row[label] = r.summary
        rows.append(row)
        fig_path = out / f"compare_{exp}_{payload:g}kg.png"
        save_figure(tracking_figure(runs, f"{exp}, {payload:g} kg: initial vs tuned {controller}"), fig_path)
        figures.append(fig_path)
    timings["compare"] = time.perf_counter() - t0

    result = PipelineResult(out_dir=out, params_file=params_file, gains_file=gains_file,
                            validated=bool(res.validated), exported=exported, comparison=rows,
                            timings_s=timings)
    result.report = out / "report.md"
    truth = _synthetic_truth(logs)
    io.write_atomic(result.report, pipeline_markdown(result, ident, res, figures, truth))
    _say(log, f"done: {result.report}")
    return result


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
                return io.load_params(cand)._asdict()
            except io.InputError:
                return None
    return None


def _pct(new, old):
    return f"{100.0 * (new / old - 1.0):+.0f} %" if old else "n/a"


def pipeline_markdown(result: PipelineResult, ident, tune_res, figures, truth=None) -> str:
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
    for w in getattr(ident, "warnings", []) or []:
        lines.append(f"\n> warning: {w}")
    lines += ["", "## 2. Tuning", "",
              f"Gains: `{rel(result.gains_file)}`; history `tune/history.csv`, figure "
              "`tune/tuning.png`, validation `tune/validation.json`.", "",
              f"Loss {tune_res.initial_loss:.5g} -> {tune_res.final_loss:.5g} "
              f"(best at iteration {tune_res.best_iteration}).", "",
              f"Start: {tune_res.provenance.get('initial_gains')}; reference (what the "
              f"acceptance gate and the relative limits compare with): "
              f"{tune_res.provenance.get('reference_gains')}.", "",
              "| gain | start | tuned |", "|---|---|---|"]
    for k in tune_res.tuned:
        lines.append(f"| {k} | {tune_res.initial[k]:.5g} | {tune_res.tuned[k]:.5g} |")
    v = tune_res.validation
    lines += ["", f"Method: {tune_res.method}; training constraints "
              f"{'met' if tune_res.feasible else 'not all met'} (largest g "
              f"{max(tune_res.constraints.values(), default=0.0):+.3f}; the training limits "
              "sit inside the gate's: 90 % of its absolute limits, half its relative "
              "tolerances).", ""]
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
