"""``hydroarc tune``: a thin CLI over :func:`tuning.tune.run_tuning` (and
:func:`tuning.pareto.pareto_front` with ``--pareto``)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from hydroarc_jax import input_limits
from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import EXPERIMENT_NAMES
from hydroarc_jax.params import perturbable_fields
from tuning.config import (CHECKPOINT_FILE, DEFAULT_TRAIN_EXPERIMENTS, DEFAULT_TRAIN_PAYLOADS_KG,
                           HELDOUT_PAYLOADS_KG, METHODS, CheckpointConfig, OptimiserConfig,
                           ScenarioConfig, TuningError, ValidationConfig, corners)
from tuning.gain_space import DEFAULT_TUNED, tunable_names
from tuning.limits import Limits
from tuning.objective import LossWeights, parse_objective

from . import options, outputs

# Only settings modules above (no JAX): `hydroarc tune --help` and argument errors answer
# without starting JAX; the tuner itself is imported when a run starts.

#: The default method: the one with the best validated objective per wall-clock second in
#: benchmarks/tune_methods.py (see docs/tuning.md, "Methods").
DEFAULT_METHOD = OptimiserConfig().method

DESCRIPTION = """\
Tune controller gains over a batch of closed-loop rollouts of the full truth plant (the plant
file's first-order valve, saturation, friction, sensor noise with fixed seeds) over payloads x
plant perturbations (the valve bandwidth at -30 %/+30 % by default) x noise seeds x
experiments, each held for its standstill after the move (4 s horizon). The objective is the
tuning loss; the limits a commissioning engineer checks are constraints: standstill command
std, pressure peak-to-peak and no oscillation in every hold window, chatter, saturation and
settled errors no worse than the initial gains' on every cell (margins below the acceptance
spec). The tuned gains are then judged held out by the acceptance gate (--accept FILE, default
data/acceptance.json): gains.json records `validated` with every criterion's numbers.

Methods: cma (pycma CMA-ES with its own constraint handling, the population evaluated as one
vmapped device-sharded batch), adam (gradient, augmented Lagrangian), hybrid (CMA-ES, then
Adam polishing). --pareto runs K CMA-ES searches with different chatter (or standstill)
limits in one batch and writes the frontier; --pick RULE writes one point's gains.json.

Outputs in --out DIR: gains.json (tuned gains + provenance + validation), history.csv,
validation.json, tuning.png; checkpoint.json every few iterations (--resume continues it
exactly). With --pareto: pareto.{json,csv,md,png}, points/K/{gains,validation}.json."""

LIMIT_FIELDS = {"hold_u_std": "hold_u_std_V", "hold_p1_pp": "hold_p1_pp_MPa",
                "hold_p2_pp": "hold_p2_pp_MPa", "osc": "hold_osc_amp_V",
                "chatter": "chatter_ratio", "saturation": "saturation_increase",
                "error": "error_ratio"}


def _pairs(text: str, flag: str) -> dict:
    """'a=1:2,b=3:4' or 'a=0.2,b=0.05' -> {name: value string}."""
    out = {}
    for item in input_limits.list_items(text, flag):
        if "=" not in item:
            raise InputError(f"expected NAME=VALUE items, got {item!r}", field=flag)
        k, v = item.split("=", 1)
        if k.strip() in out:
            raise InputError(f"{k.strip()!r} is given twice; give each name once", field=flag)
        out[k.strip()] = v.strip()
    if not out:
        raise InputError("empty", field=flag)
    return out


def _bounds(text: str, valid) -> dict:
    out = {}
    for name, rng in _pairs(text, "--bounds").items():
        if name not in valid:
            raise InputError(f"unknown gain {name!r}; valid: {', '.join(valid)}", field="--bounds")
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise InputError(f"expected {name}=LO:HI, got {name}={rng}", field="--bounds") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
            raise InputError(f"{name}: need 0 < LO < HI, got {lo:g}:{hi:g} (empty, reversed or "
                             "non-positive range)", field="--bounds")
        out[name] = (lo, hi)
    return out


def _perturbation(text: str) -> dict:
    if text.strip().lower() in ("none", "0", ""):
        return {}
    out = {}
    valid = perturbable_fields()
    for name, v in _pairs(text, "--perturb").items():
        if name not in valid:
            raise InputError(f"unknown plant field {name!r}; valid: {', '.join(valid)}",
                             field="--perturb")
        try:
            frac = float(v)
        except ValueError:
            frac = float("nan")
        if not -1.0 < frac < 1.0:
            raise InputError(f"{name}: relative half-width must be in (-1, 1), got {v!r}",
                             field="--perturb")
        out[name] = frac
    return out


def _limits(text: str | None, base: Limits) -> Limits:
    if text is None:
        return base
    if text.strip().lower() == "none":
        return Limits.none()
    kw = {}
    for name, v in _pairs(text, "--limits").items():
        if name not in LIMIT_FIELDS:
            raise InputError(f"unknown limit {name!r}; valid: {', '.join(LIMIT_FIELDS)}",
                             field="--limits")
        if v.lower() in ("none", "off"):
            kw[LIMIT_FIELDS[name]] = None
            continue
        try:
            x = float(v)
        except ValueError:
            x = float("nan")
        if not (math.isfinite(x) and x >= 0):
            raise InputError(f"{name}: expected a number >= 0 or 'off', got {v!r}",
                             field="--limits")
        kw[LIMIT_FIELDS[name]] = x
    return base.with_(**kw)


def _sweep(text: str) -> tuple:
    from tuning.pareto import SWEEPS

    if "=" not in text:
        raise InputError(f"expected KIND=V1,V2,... (KIND: {', '.join(SWEEPS)}), got {text!r}",
                         field="--pareto")
    kind, vals = text.split("=", 1)
    kind = kind.strip()
    if kind not in SWEEPS:
        raise InputError(f"unknown limit {kind!r}; valid: {', '.join(SWEEPS)}", field="--pareto")
    values = options.parse_floats(vals, "--pareto")
    if len(values) < 2 or any(v <= 0 for v in values):
        raise InputError("need at least two limit values, each > 0", field="--pareto")
    return (kind, tuple(values))


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity where the system tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def configure_devices(n: int | None) -> int:
    """One CPU device per core (or ``n``) before JAX starts; if JAX is already running (a
    call from Python), keep its devices (with a warning when ``n`` asked for others)."""
    import jax

    from hydroarc_jax.parallel import configure_cpu_devices

    try:
        configure_cpu_devices(n)
    except RuntimeError as e:
        if n is not None:
            print(f"hydroarc tune: warning: {e}", file=sys.stderr)
    return len(jax.local_devices())


def run(args) -> int:
    controller = args.controller
    out = Path(args.out)
    # -- re-pick on a finished front -------------------------------------------------------
    if args.pick is not None and args.pareto is None:
        from tuning.pareto import PARETO_FILE, check_rule, pick_from_dir

        try:
            check_rule(args.pick)
        except ValueError as e:
            raise InputError(str(e), field="--pick") from None
        if not (out / PARETO_FILE).is_file():
            raise InputError("holds no Pareto front: run with --pareto first (--pick alone "
                             "re-picks on a finished front)", path=out / PARETO_FILE)
        try:
            index, path = pick_from_dir(out, args.pick)
        except ValueError as e:
            print(f"hydroarc tune: {e}", file=sys.stderr)
            return 1
        print(f"picked point {index} by {args.pick!r}: wrote {path}")
        return 0
    # -- check every input before anything is written ---------------------------------------
    valid_tunable = tunable_names(controller)
    tuned = (options.parse_names(args.tune, valid_tunable, "--tune") if args.tune
             else list(DEFAULT_TUNED[controller]))
    if args.tune_wf and "wf" not in tuned:
        tuned.append("wf")
    bounds = _bounds(args.bounds, valid_tunable) if args.bounds else {}
    missing = [n for n in bounds if n not in tuned]
    if missing:
        raise InputError(f"bounds for gain(s) {missing} that are not tuned (tuned: "
                         f"{', '.join(tuned)})", field="--bounds")
    experiments = options.parse_experiments(args.experiments, "--experiments")
    payloads = options.parse_payloads(args.payloads_kg, args.allow_payload_outside,
                                      "--payloads-kg", "hydroarc tune")
    heldout = options.parse_payloads(args.heldout_payloads_kg, args.allow_payload_outside,
                                     "--heldout-payloads-kg", "hydroarc tune")
    try:
        parse_objective(args.objective)
    except ValueError as e:
        raise InputError(str(e), field="--objective") from None
    for flag, v in (("--seeds", args.seeds), ("--iterations", args.iterations),
                    ("--checkpoint-every", args.checkpoint_every),
                    ("--heldout-seeds", args.heldout_seeds), ("--popsize", args.popsize)):
        if v < 1:
            raise InputError(f"must be >= 1, got {v}", field=flag)
    if args.popsize < 2:
        raise InputError(f"must be >= 2, got {args.popsize}", field="--popsize")
    if args.polish_iterations < 0:
        raise InputError(f"must be >= 0, got {args.polish_iterations}", field="--polish-iterations")
    for flag, v in (("--horizon-s", args.horizon_s), ("--lr", args.lr), ("--clip", args.clip),
                    ("--sigma0", args.sigma0)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"must be a positive number, got {v}", field=flag)
    if not (math.isfinite(args.chatter_weight) and args.chatter_weight >= 0):
        raise InputError(f"must be >= 0, got {args.chatter_weight}", field="--chatter-weight")
    if args.heldout_duration is not None and not (math.isfinite(args.heldout_duration)
                                                  and args.heldout_duration > 0):
        raise InputError(f"must be > 0, got {args.heldout_duration}", field="--heldout-duration")
    if args.devices is not None:
        cores = available_cores()
        if not 1 <= args.devices <= cores:
            raise InputError(f"must be 1 .. {cores} (the CPU cores this process may use: more "
                             f"devices than cores only splits the same cores), got "
                             f"{args.devices}", field="--devices")
    perturbation = _perturbation(args.perturb)
    sweep = _sweep(args.pareto) if args.pareto is not None else None
    if sweep is not None and args.method not in (None, "cma"):
        raise InputError(f"--pareto runs CMA-ES searches only; it cannot be combined with "
                         f"--method {args.method} (leave --method out, or give cma)",
                         field="--method")
    if args.method is None:
        args.method = "cma" if sweep is not None else DEFAULT_METHOD
    if args.pick is not None:
        from tuning.pareto import check_rule

        try:
            check_rule(args.pick)
        except ValueError as e:
            raise InputError(str(e), field="--pick") from None
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", path=out)
    ckpt = out / CHECKPOINT_FILE
    if args.resume and not ckpt.exists():
        raise InputError("no checkpoint to resume from (run without --resume first)", path=ckpt)
    if not args.resume and ckpt.exists():
        raise InputError("holds a checkpoint of an earlier run: pass --resume to continue it, "
                         "or choose another --out", path=ckpt)
    from hydroarc_jax import gains_files, params_verdict, plant_files

    if args.params is not None:
        plant_files.load_params(args.params)  # raises InputError naming the file and field
        # A failed identification verdict is refused (exit 2) unless --force.
        for w in params_verdict.check_params_status(args.params, force=args.force):
            print(f"hydroarc tune: warning: {w}", file=sys.stderr)
        plant_files.model_block(args.params)  # the valve order etc. the truth plant is built with
    if args.init is not None:
        gains_files.load_gains(args.init, controller)  # InputError naming file and field
        note = gains_files.controller_note(args.init, controller)
        if note:
            print(f"hydroarc tune: note: --init {note}", file=sys.stderr)
    if args.reference is not None:
        from tuning.tune import gains_controller

        # the gate may judge against another controller's gains (the machine runs ARC1,
        # ARC1-V is tuned): the file's own controller reads it
        gains_files.load_gains(args.reference, gains_controller(args.reference, controller))
    spec = None
    from tuning.acceptance import AcceptanceSpec

    spec = AcceptanceSpec.load(args.accept)  # InputError naming the file and the field
    limits = _limits(args.limits, Limits.from_acceptance(spec))
    if not (math.isfinite(args.ref_weight) and args.ref_weight >= 0):
        raise InputError(f"must be >= 0, got {args.ref_weight}", field="--ref-weight")
    if "wf" in tuned and args.ref_weight == 0:
        print("hydroarc tune: warning: tuning wf with --ref-weight 0 lets the tuner slow the "
              "reference filter, which lowers the error against x1d but not against xLd",
              file=sys.stderr)
    weights = LossWeights(chatter=args.chatter_weight, ref_rms=args.ref_weight)
    try:
        scen = ScenarioConfig(experiments=tuple(experiments), payloads_kg=tuple(payloads),
                              seeds=args.seeds, perturbations=corners(perturbation),
                              horizon_s=args.horizon_s,
                              horizons_by_experiment=parse_horizons(args.horizons))
        opt = OptimiserConfig(method=args.method, iterations=args.iterations,
                              learning_rate=args.lr, clip_norm=args.clip,
                              polish_iterations=args.polish_iterations, popsize=args.popsize,
                              sigma0=args.sigma0, seed=args.cma_seed, objective=args.objective,
                              weights=weights, limits=limits, tuned=tuple(tuned), bounds=bounds)
        ck = CheckpointConfig(out, args.checkpoint_every, args.resume)
        val = ValidationConfig(payloads_kg=tuple(heldout), seed_count=args.heldout_seeds,
                               duration_s=args.heldout_duration, acceptance=spec,
                               reference_gains=args.reference)
    except ValueError as e:
        raise InputError(str(e)) from None
    outputs.claim_tune(out, args)  # output preflight, folder lock, manifest (app/outputs.py)
    n_dev = configure_devices(args.devices)

    if sweep is not None:
        return _run_pareto(args, controller, scen, opt, ck, val, sweep, n_dev)
    from tuning.tune import run_tuning, write_outputs

    try:
        result = run_tuning(controller, args.params, args.init, scen, opt, ck, val,
                            progress=not args.quiet)
    except ValueError as e:  # settings the library refused (bounds, resume mismatch ...)
        raise InputError(str(e)) from None
    except TuningError as e:
        print(f"hydroarc tune: {e}", file=sys.stderr)
        return 1
    paths = write_outputs(result, out, plot=not args.no_plots)
    v = result.validation
    from tuning.tune import summary_lines

    print(f"tuned {controller} ({result.method}, {n_dev} device(s), {result.wall_s:.0f} s)")
    for line in summary_lines(result):
        print(f"  {line}")
    print("  gains: start -> tuned")
    for name, val_ in result.tuned.items():
        print(f"    {name:8s} {result.initial[name]:.5g} -> {val_:.5g}")
    if v is not None:
        print(f"  acceptance gate ({(v.acceptance or {}).get('source', 'gate')}), held out, "
              "reference -> tuned:")
        for e in v.tuned:
            t, i = v.tuned[e], v.initial[e]
            key = "mean_max_error_settled_m" if "mean_max_error_settled_m" in t else "mean_max_error_m"
            print(f"    {e:9s} mean settled max error {i[key] * 1e3:.3f} -> {t[key] * 1e3:.3f} mm "
                  f"({(t[key] / i[key] - 1) * 100:+.1f} %), chatter {i['mean_du_rms_V']:.3f} -> "
                  f"{t['mean_du_rms_V']:.3f} V")
        for r in v.reasons:
            print(f"  not validated: {r}")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return outputs.diverged_exit("hydroarc tune", v, out)  # 1: a held-out rollout diverged


def _run_pareto(args, controller, scen, opt, ck, val, sweep, n_dev) -> int:
    from tuning.pareto import pareto_front, write_pareto_outputs

    try:
        res = pareto_front(controller, args.params, args.init, scen, opt, sweep, ck, val,
                           progress=not args.quiet)
    except ValueError as e:
        raise InputError(str(e)) from None
    try:
        paths = write_pareto_outputs(res, args.out, args.pick, plot=not args.no_plots)
        picked_err = None
    except ValueError as e:
        paths, picked_err = {}, e
    print(f"Pareto front of {len(res.points)} CMA-ES searches ({sweep[0]} limits "
          f"{', '.join(f'{v:g}' for v in sweep[1])}; {n_dev} device(s), {res.wall_s:.0f} s)")
    print(f"  {'point':>5s} {'limit':>6s} {'valid':>5s} {'front':>5s} {'error mm':>9s} "
          f"{'chatter':>8s}")
    if res.initial:
        print(f"  {'init':>5s} {'-':>6s} {'-':>5s} {'-':>5s} {res.initial['error_mm']:9.3f} "
              f"{1.0:8.3f}")
    for p in res.points:
        print(f"  {p.index:5d} {p.limit:6g} {('yes' if p.validated else 'no'):>5s} "
              f"{('yes' if p.on_front else ''):>5s} {p.error_mm:9.3f} {p.chatter_ratio:8.3f}")
    if picked_err is not None:
        print(f"hydroarc tune: --pick {args.pick}: {picked_err}", file=sys.stderr)
        return 1
    if "gains" in paths:
        print(f"picked by {args.pick!r}: {paths['gains']}")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


def parse_horizons(text) -> dict:
    """``--horizons sine=full,slow-p2p=4`` -> {'sine': None, 'slow-p2p': 4.0} ('' -> {})."""
    out = {}
    for name, value in (_pairs(text, "--horizons") if (text or "").strip() else {}).items():
        if value == "full":
            out[name] = None
            continue
        try:
            v = float(value)
        except ValueError:
            raise InputError(f"{name}: expected seconds or 'full', got {value!r}",
                             field="--horizons") from None
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"{name}: must be a positive number of seconds, got {v}",
                             field="--horizons")
        out[name] = v
    return out


def register(sub) -> None:
    p = sub.add_parser("tune", help="tune controller gains over a scenario batch (CMA-ES, "
                       "Adam or both; constraints; Pareto front)", description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    options.add_params(p)
    options.add_controller(p)
    p.add_argument("--init", metavar="GAINS", help="starting gains.json (default: the paper's "
                   "ARC gains / the classical PID+FF)")
    p.add_argument("--reference", metavar="GAINS", help="the gains the acceptance gate "
                   "judges against (chatter, saturation and error relative to them; the "
                   "required improvement): the gains the machine runs today (default: the "
                   "starting gains)")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="cma: pycma CMA-ES (population as one sharded batch); adam: gradient "
                   "with an augmented Lagrangian; hybrid: CMA-ES then Adam polishing "
                   f"(default {DEFAULT_METHOD}: the benchmark's winner, see docs/tuning.md; "
                   "--pareto: cma, the only method it runs)")
    options.add_payloads(p, DEFAULT_TRAIN_PAYLOADS_KG, "tuning payloads, kg")
    p.add_argument("--experiments", default=",".join(DEFAULT_TRAIN_EXPERIMENTS),
                   help=f"comma list of {', '.join(EXPERIMENT_NAMES)}, FILE.json:NAME (your "
                        "experiments file) or FILE.csv (time s, position m) (default %(default)s)")
    options.add_seeds(p, 1, "noise seeds 0..N-1 (default %(default)s)")
    p.add_argument("--perturb", default="valve_hz=0.3", metavar="F=REL,...",
                   help="plant perturbations: nominal plus all-low/all-high corners of these "
                   "relative half-widths; a negative one moves that field the other way "
                   "('none' for nominal only; default %(default)s: the valve bandwidth at "
                   "-30 %% and +30 %%, as the acceptance checks)")
    options.add_horizon(p, ScenarioConfig().horizon_s, "tune on the first S seconds of each "
                        "experiment (default %(default)s: every move and its standstill)")
    p.add_argument("--horizons", metavar="EXP=S|full,...", default="",
                   help="other horizons for some experiments, e.g. sine=full: the sine's "
                   "whole 16 s (the adaptation's slow drift on a long sine shows only after "
                   "its first period; make demo tunes so); each horizon is its own vmapped "
                   "group")
    p.add_argument("--objective", default="mean", help="mean | worst | cvar:ALPHA over the "
                   "scenario losses (default %(default)s)")
    p.add_argument("--iterations", type=int, default=OptimiserConfig().iterations,
                   help="CMA-ES generations (cma, hybrid) or Adam steps (adam) "
                   "(default %(default)s)")
    p.add_argument("--popsize", type=int, default=OptimiserConfig().popsize,
                   help="CMA-ES population (default %(default)s)")
    p.add_argument("--sigma0", type=float, default=OptimiserConfig().sigma0,
                   help="CMA-ES initial step in log-gain (default %(default)s)")
    p.add_argument("--cma-seed", type=int, default=OptimiserConfig().seed,
                   help="CMA-ES seed (default %(default)s)")
    p.add_argument("--polish-iterations", type=int,
                   default=OptimiserConfig().polish_iterations,
                   help="Adam steps after CMA-ES (hybrid; default %(default)s)")
    p.add_argument("--lr", type=float, default=0.05, help="Adam learning rate on log-gains "
                   "(default %(default)s: about 5 %% per step)")
    p.add_argument("--clip", type=float, default=1.0, help="global-norm gradient clip")
    p.add_argument("--tune", metavar="NAMES", help="gains to tune (default: "
                   f"{','.join(DEFAULT_TUNED['arc1'])} for ARC, {','.join(DEFAULT_TUNED['pid'])} "
                   "for PID)")
    p.add_argument("--tune-wf", action="store_true", help="also tune the reference-filter "
                   "bandwidth wf (note: errors are measured against the filtered reference)")
    p.add_argument("--bounds", metavar="NAME=LO:HI,...", help="bounds of tuned gains")
    p.add_argument("--accept", metavar="FILE", help="acceptance spec of the gate (default: "
                   "the bundled data/acceptance.json); the training limits derive from it")
    p.add_argument("--limits", metavar="NAME=V,...",
                   help="override training limits (" + ", ".join(LIMIT_FIELDS) + "; a value "
                   "or 'off'), or 'none' for no constraint at all; default: the acceptance "
                   "spec's with a margin (90 %% of the absolute limits, half the relative "
                   "tolerances)")
    p.add_argument("--pareto", nargs="?", const="chatter=0.8,0.9,1.0,1.05,1.2", default=None,
                   metavar="KIND=V1,V2,...",
                   help="run one CMA-ES search per limit value in one batch (KIND: chatter "
                   "ratio or hold_u_std V; default %(const)s) and write the frontier")
    p.add_argument("--pick", metavar="RULE", help="write gains.json of one front point: "
                   "min-error, min-chatter, knee, chatter<=R, error<=MM (alone: re-pick on "
                   "the front already in --out)")
    p.add_argument("--chatter-weight", type=float, default=LossWeights().chatter,
                   help="weight of the chatter term per V RMS increment (default %(default)s)")
    p.add_argument("--ref-weight", type=float, default=0.0,
                   help="weight per mm RMS error against the unfiltered reference xLd "
                   "(default %(default)s; give one when tuning wf)")
    options.add_payloads(p, HELDOUT_PAYLOADS_KG, "validation payloads, kg (added to the "
                         "acceptance spec's)", flag="--heldout-payloads-kg", with_allow=False)
    p.add_argument("--heldout-seeds", type=int, default=2,
                   help="number of unseen validation noise seeds (default %(default)s)")
    p.add_argument("--heldout-duration", type=float, default=None, metavar="S",
                   help="validation rollout length (default: each experiment's full length)")
    p.add_argument("--devices", type=int, default=None, metavar="N",
                   help="CPU devices to shard the batches over (default: one per core)")
    p.add_argument("--checkpoint-every", type=int, default=5, metavar="N")
    p.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.json")
    p.add_argument("--force", action="store_true",
                   help="tune on a --params file whose identification verdict (its 'status', "
                   "written by hydroarc identify) is 'failed' (refused with exit 2 otherwise); "
                   "a warning names the reasons recorded in the file")
    options.add_no_plots(p, "tuning.png / pareto.png")
    options.add_quiet(p)
    options.add_out(p)
    p.set_defaults(func=run)
