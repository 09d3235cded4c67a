"""``hydroarc synth-logs`` and ``hydroarc identify``: thin wrappers over
:func:`hydroarc.synth_logs.synth_logs` and :func:`identification.identify`."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from hydroarc_jax import input_limits
from hydroarc_jax.errors import InputError

from . import options, outputs

SYNTH_HELP = """\
Write synthetic constant-velocity test logs (one CSV per run) and the truth.json they were
generated from. Each run is the closed loop (ARC1 by default) on the truth plant with its
first-order valve, accelerating, holding one speed and decelerating, once extending and once retracting
per speed; 1 kHz; sensor noise per the spec (x 0.3 mm, p 0.3 bar). The default truth differs
from the bundled defaults in kq1, kq2, beta_e and friction, and carries a 10 kg payload."""

IDENTIFY_HELP = """\
Identify kq1, kq2, beta_e and the friction curve (Fc, Fs, vs, b_v) from constant-velocity test
logs. Static stage: flow gains and friction points from the detected steady windows. Dynamic
stage: the differentiable plant driven by the logged valve command, fitted by output error over
multiple-shooting segments (Levenberg-Marquardt); the valve bandwidth valve_hz too; on model
mismatch a structure search (second-order valve, measurement delay, leakage); robust standard
errors and 95 % intervals (--covariance); a verdict ok / warning / failed with its reasons
(failed: exit 1, the files are still written, and tune/pipeline refuse them without --force).
Writes the full parameter set (identified fields replaced) to --out.

CSV format: header row with t, x, p1, p2, u (optional v, ps, pr); units as name[unit]
(t[ms], x[mm], v[mm/s], p[bar|MPa|kPa|psi|Pa]); '#' comments; '# key: value' metadata before
the header (e.g. '# payload_kg: 45'). See docs/identification.md."""


def _speeds(text):
    try:
        vals = tuple(input_limits.check_distinct(
            [float(s) for s in input_limits.list_items(text, "--speeds")], "--speeds"))
    except InputError as e:
        raise argparse.ArgumentTypeError(e.message) from None
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of speeds") from None
    if not vals or any(not 0.0 < v <= 1.0 for v in vals):
        raise argparse.ArgumentTypeError("speeds must be in (0, 1] m/s")
    return vals


def synth_main(args) -> int:
    from hydroarc_jax import input_limits, plant_files

    from .synth_logs import DEFAULT_SPEEDS, default_truth, synth_logs

    out = Path(args.out)
    input_limits.check_seed(args.seed)
    truth = plant_files.load_params(args.params) if args.params else default_truth()
    if args.payload is not None:
        input_limits.check_payloads([args.payload], allow_outside=True, field="--payload")
        truth = truth._replace(payload_kg=args.payload)
    outputs.claim("hydroarc synth-logs", out, inputs=(args.params,), files=("truth.json",),
                  lock=False)
    print(f"hydroarc synth-logs: simulating {2 * len(args.speeds or DEFAULT_SPEEDS)} closed-loop "
          f"runs ({args.controller}) ...", file=sys.stderr)
    logs = synth_logs(out, seed=args.seed, truth=truth, speeds=args.speeds or DEFAULT_SPEEDS,
                      controller=args.controller, noise=not args.no_noise)
    print(f"wrote {len(logs)} logs and truth.json to {out}")
    return 0



def _load_options(args):
    """The loader settings of the --delimiter, --decimal, --no-unit-checks, --resample,
    --max-gap and --u-full-scale-ma flags."""
    from identification.logs import LoadOptions

    delimiter = {"tab": "\t", "\\t": "\t"}.get(args.delimiter, args.delimiter)
    if delimiter is not None and len(delimiter) != 1:
        raise InputError(f"expected one character or 'tab', got {args.delimiter!r}",
                         field="--delimiter")
    kw = {}
    for flag, name, value in (("--resample", "resample", args.resample),
                              ("--max-gap", "max_gap_s", args.max_gap),
                              ("--u-full-scale-ma", "u_full_scale_ma", args.u_full_scale_ma)):
        if value is not None:
            kw[name] = value
    if args.max_gap is not None and args.resample is None:
        raise InputError("only means something with --resample", field="--max-gap")
    try:
        return LoadOptions(delimiter=delimiter, decimal=args.decimal,
                           plausibility=not args.no_unit_checks, **kw)
    except InputError as e:
        flag = {"resample": "--resample", "max_gap_s": "--max-gap",
                "u_full_scale_ma": "--u-full-scale-ma"}.get(e.field, "--delimiter")
        raise InputError(e.message, field=flag) from None
    except ValueError as e:
        raise InputError(str(e), field="--delimiter") from None


def _payloads(items) -> dict | None:
    """['run3.csv=12.5', ...] -> {'run3.csv': 12.5} (--payload-kg FILE=KG)."""
    out = {}
    for item in items or ():
        if "=" not in item:
            raise InputError(f"expected FILE=KG, got {item!r}", field="--payload-kg")
        k, v = item.rsplit("=", 1)
        try:
            kg = float(v)
        except ValueError:
            kg = float("nan")
        if not (math.isfinite(kg) and 0 <= kg):
            raise InputError(f"{k}: expected a payload >= 0 kg, got {v!r}", field="--payload-kg")
        out[k.strip()] = kg
    return out or None


def _name_values(items, flag: str, valid) -> dict:
    """['kq1=1e-9,Ctm=2e-13', 'vs=0.003'] -> {name: float > 0}, names from ``valid``."""
    out = {}
    for item in [t for text in items for t in input_limits.list_items(text, flag)]:
        if "=" not in item:
            raise InputError(f"expected NAME=STD items, got {item!r}", field=flag)
        k, v = (x.strip() for x in item.split("=", 1))
        if k in out:
            raise InputError(f"{k!r} is given twice; give each name once", field=flag)
        if k not in valid:
            raise InputError(f"unknown parameter {k!r}; valid: {', '.join(valid)}", field=flag)
        try:
            x = float(v)
        except ValueError:
            x = float("nan")
        if not (math.isfinite(x) and x > 0):
            raise InputError(f"{k}: expected a number > 0 (SI), got {v!r}", field=flag)
        out[k] = x
    return out


def identify_config(args):
    """The :class:`identification.IdentifyConfig` of the identify flags (every setting the
    Python API has that a command-line user needs), each checked with the flag named."""
    import dataclasses

    from hydroarc_jax.plant import PlantConfig
    from identification import IdentifyConfig
    from identification import dynamic_fit as dfit
    from identification.logs import parse_column_map

    fittable = tuple(dfit.FITTABLE)
    valve_model = args.valve_model if args.valve_model is not None else "auto"
    delay = args.delay_samples if args.delay_samples is not None else "auto"
    if delay != "auto":
        try:
            delay = int(delay)
        except ValueError:
            delay = -1
        if not 0 <= delay <= 50:
            raise InputError(f"expected 'auto' or a number of samples 0..50, got "
                             f"{args.delay_samples!r}", field="--delay-samples")
    leakage_search = not args.no_leakage_search
    if args.no_structure_search:
        clash = [f for f, v in (("--valve-model auto", args.valve_model == "auto"),
                                ("--delay-samples auto", args.delay_samples == "auto"))
                 if v]
        if clash:
            raise InputError(f"contradicts {', '.join(clash)}", field="--no-structure-search")
        valve_model = "config"
        delay = 0 if args.delay_samples is None else delay
        leakage_search = False
    carry = ()
    if args.carry_priors is not None and args.carry_priors.strip().lower() not in ("none", ""):
        carry = tuple(input_limits.list_items(args.carry_priors, "--carry-priors"))
        bad = [n for n in carry if n not in fittable]
        if bad:
            raise InputError(f"unknown parameter(s) {bad}; valid: {', '.join(fittable)}",
                             field="--carry-priors")
    elif args.carry_priors is None:
        carry = IdentifyConfig().carry_priors
    prior_std = _name_values(args.prior_std, "--prior-std", fittable) or None
    if args.max_rel_std is not None and not (math.isfinite(args.max_rel_std)
                                             and 0 < args.max_rel_std <= 10):
        raise InputError(f"expected a relative standard error in (0, 10], got "
                         f"{args.max_rel_std!r}", field="--max-rel-std")
    for flag, v in (("--segment-s", args.segment_s), ("--prefix-s", args.prefix_s)):
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"must be > 0 seconds, got {v!r}", field=flag)
    if args.max_iter < 1:
        raise InputError(f"must be >= 1, got {args.max_iter}", field="--max-iter")
    kw = dict(fix=args.fix, columns=parse_column_map(args.columns), payloads=_payloads(args.payload_kg),
              fit_offset=args.fit_offset,
              fit_valve=args.fit_valve, fit_leakage=args.fit_leakage,
              dynamic=not args.static_only, segment_s=args.segment_s, prefix_s=args.prefix_s,
              max_iter=args.max_iter, covariance=args.covariance, valve_model=valve_model,
              delay_samples=delay, leakage_search=leakage_search, carry_priors=carry,
              propagate_held=not args.conditional_intervals, prior_std=prior_std,
              plant_config=dataclasses.replace(PlantConfig(), valve_order=args.valve_order),
              load_options=_load_options(args))
    if args.max_rel_std is not None:
        kw["max_rel_std"] = args.max_rel_std
    return IdentifyConfig(**kw)


def identify_main(args) -> int:
    from tqdm import tqdm

    from identification import identify

    out = Path(args.out)
    cfg = identify_config(args)
    # Output paths before any work: writable, not an input, locked against a second run.
    inputs = [*args.logs, *(args.validate or []), args.init]
    outputs.check_input_names(inputs, "LOGS")
    if args.report is not None and os.path.abspath(args.report) == os.path.abspath(out):
        raise InputError("is also --out: give the report its own folder", args.report,
                         field="--report")
    outputs.lock_file_output("hydroarc identify", out, inputs=inputs)
    if args.report is not None:
        outputs.claim("hydroarc identify", args.report, inputs=inputs, flag="--report")
    bar = None

    def progress(it, cost, lam):
        nonlocal bar
        if args.quiet:
            return
        if bar is None:
            bar = tqdm(total=args.max_iter, desc="dynamic fit (LM)", unit="it", file=sys.stderr)
        if it > 0:
            bar.update(1)
        bar.set_postfix(cost=f"{cost:.6g}", damping=f"{lam:.2g}")

    if not args.quiet:
        print("hydroarc identify: loading logs, static stage, compiling the plant model "
              "(first call takes a while) ...", file=sys.stderr)
    try:
        res = identify(args.logs, cfg, init=args.init, validate=args.validate,
                       progress=progress)
    finally:
        if bar is not None:
            bar.close()
    # Everything is computed and checked: only now are files written.
    res.save(out)
    if args.report is not None:
        res.write_report(args.report)
    print(f"{'parameter':>12s} {'value':>12s} {'std. error':>11s}   95 % interval")
    for name, se in res.std_errors.items():
        v = float(getattr(res.params, name))
        lo, hi = res.intervals.get(name, (float("nan"), float("nan")))
        print(f"{name:>12s} {v:12.5g} {se:11.3g}   [{lo:.5g}, {hi:.5g}]")
    for name, h in res.held.items():  # not estimated: a value, never an error or interval
        print(f"{name:>12s} {h['value']:12.5g} {'held':>11s}   ({h.get('why', 'held')})")
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"verdict: {res.status}", file=sys.stderr)
    for r in res.reasons:
        print(f"  {r}", file=sys.stderr)
    print(f"wrote {out}" + (f" and the report in {args.report}" if args.report else ""))
    # A failed verdict (the model does not describe the logs, nothing identifiable, a
    # parameter at a plausibility bound, a failed stage) exits 1; the files are written.
    return 1 if res.status == "failed" else 0


def register(subparsers) -> None:
    from .run_plan import DEFAULT_SPEEDS

    p = subparsers.add_parser("synth-logs", help="write synthetic constant-velocity test logs",
                              description=SYNTH_HELP,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the CSV logs and truth.json")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--params", metavar="TRUTH.json",
                   help="truth plant parameter file (default: the built-in synthetic truth)")
    p.add_argument("--speeds", type=_speeds, metavar="V1,V2,...",
                   help=f"constant speeds in m/s (default {','.join(map(str, DEFAULT_SPEEDS))})")
    p.add_argument("--payload", type=float, metavar="KG", help="payload of the truth plant, kg")
    options.add_controller(p, help="closed-loop controller of the test runs (default arc1)")
    p.add_argument("--no-noise", action="store_true", help="exact measurements")
    p.set_defaults(func=synth_main)

    q = subparsers.add_parser("identify", help="identify flow gains, bulk modulus and friction from logs",
                              description=IDENTIFY_HELP,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("logs", nargs="+", metavar="LOGS", help="CSV log files or folders of them")
    q.add_argument("--out", required=True, metavar="params.json", help="output parameter file")
    q.add_argument("--report", metavar="DIR", help="write report.md and figures to DIR")
    q.add_argument("--fix", action="append", metavar="NAME=VALUE", default=[],
                   help="hold a parameter fixed (any plant parameter; repeatable)")
    q.add_argument("--init", metavar="FILE",
                   help="initial/base parameter file (default: the bundled plant); fields that "
                   "are not identified are copied from it")
    q.add_argument("--validate", nargs="+", metavar="LOGS", default=None,
                   help="held-out logs to predict with the identified parameters (report)")
    q.add_argument("--columns", metavar="NAME=COL,...",
                   help="map file column names to t, x, v, p1, p2, ps, pr, u, optionally with "
                   "the unit the file writes that column in, converted to SI (e.g. "
                   "time=t,pos_mm=x[mm],pA=p1[bar]); ';' or tab delimiters, decimal commas "
                   "and a units row under the header are detected")
    q.add_argument("--fit-offset", action="store_true", help="also fit the valve null offset")
    q.add_argument("--fit-valve", dest="fit_valve", action="store_true", default=True,
                   help="fit the valve bandwidth valve_hz (the default; dropped with a warning "
                   "when the logs carry no information on it)")
    q.add_argument("--no-fit-valve", dest="fit_valve", action="store_false",
                   help="hold valve_hz at the --init file's value")
    q.add_argument("--fit-leakage", action="store_true", help="also fit the leakages Ctm, Cem1, Cem2")
    q.add_argument("--static-only", action="store_true", help="skip the dynamic stage")
    q.add_argument("--segment-s", type=float, default=0.5, metavar="S",
                   help="multiple-shooting segment length in s (default 0.5)")
    q.add_argument("--max-iter", type=int, default=40, help="Levenberg-Marquardt iteration limit")
    q.add_argument("--delimiter", metavar="CHAR", default=None,
                   help="column separator: ',', ';', 'tab' or one character (default: detected "
                   "from the header and the first data row)")
    q.add_argument("--decimal", choices=(".", ","), default=None,
                   help="decimal mark (default: a comma when the separator is not one and the "
                   "data has commas and no points)")
    q.add_argument("--no-unit-checks", action="store_true",
                   help="skip the unit-slip and metadata plausibility checks (only for a rig "
                   "outside the bounds of identification/log_checks.py)")
    q.add_argument("--resample", nargs="?", type=float, const=1e-3, default=None, metavar="S",
                   help="resample every log onto a fixed period (default 0.001 s, the control "
                   "period) before the checks: x, p1, p2 linearly interpolated, the command u "
                   "held; for logs with sampling jitter or short gaps")
    q.add_argument("--max-gap", type=float, default=None, metavar="S",
                   help="with --resample: the longest gap bridged (default 0.01 s); a longer "
                   "one is refused, naming its line")
    q.add_argument("--u-full-scale-ma", type=float, default=None, metavar="MA",
                   help="for a command logged in mA (u[mA]): the current that means the full "
                   "command u_max (e.g. 10 for a +-10 mA valve); or '# u_full_scale_mA: 10' in "
                   "the file. A command in %% of u_max (u[%%]) needs nothing")
    q.add_argument("--payload-kg", action="append", default=[], metavar="FILE=KG",
                   help="payload of a log whose file does not say it (a '# payload_kg: KG' "
                   "line); FILE is its path or name; repeatable")
    g = q.add_argument_group(
        "structure search", "When the residuals of the first fit show model mismatch (a "
        "channel's residual variance above 2x the noise, or residuals not white in more than "
        "10 % of the series), identify tries a second-order valve, a measurement delay of 1 "
        "then 2 samples and a free cross-port leakage Ctm, each kept only when it lowers the "
        "cost significantly; the chosen structure is written under 'model' in params.json")
    g.add_argument("--valve-order", type=int, choices=(1, 2), default=1,
                   help="valve model of the first fit: 1 first-order lag (default), 2 "
                   "second-order (valve_zeta fitted too)")
    g.add_argument("--valve-model", choices=("auto", "config"), default=None,
                   help="auto (default): also try the second-order valve when the residuals "
                   "call for it; config: only the --valve-order valve")
    g.add_argument("--delay-samples", metavar="auto|N", default=None,
                   help="measurement delay between the command and x, p1, p2 in samples: auto "
                   "(default: 0, and 1 or 2 tried on mismatch) or a fixed 0..50")
    g.add_argument("--no-leakage-search", action="store_true",
                   help="do not try freeing the cross-port leakage Ctm on mismatch")
    g.add_argument("--no-structure-search", action="store_true",
                   help="fit only the given structure: --valve-model config, --delay-samples 0 "
                   "(unless given), --no-leakage-search (intervals on mismatched logs are then "
                   "too narrow: the verdict says so)")
    u = q.add_argument_group(
        "uncertainty", "How the standard errors and 95 % intervals are computed, and what "
        "happens to a parameter the logs cannot identify")
    u.add_argument("--covariance", choices=("robust", "gauss-newton", "segments", "logs"),
                   default="robust",
                   help="robust (default): per parameter the widest of the Gauss-Newton and the "
                   "two cluster-sandwich intervals (honest under model mismatch, measured in "
                   "docs/identification.md); gauss-newton: s^2 H^-1 (exact model, white noise); "
                   "segments / logs: the sandwich clustered over 0.5 s segments / over logs "
                   "(Student-t with logs-1 dof)")
    u.add_argument("--max-rel-std", type=float, default=None, metavar="R",
                   help="a parameter whose relative standard error would exceed R is not "
                   "identifiable and is held at its prior, the --init file's value (default "
                   "0.1)")
    u.add_argument("--prior-std", action="append", default=[], metavar="NAME=STD,...",
                   help="prior standard deviation (SI) of a parameter when it is held "
                   "(default: the --init file's std_errors, else 20 %% for kq, 30 %% for the "
                   "valve, 50 %% for beta_e and friction, 1e-13 for Ctm); repeatable")
    u.add_argument("--carry-priors", metavar="NAMES|none", default=None,
                   help="parameters held at the --init file's value whose prior uncertainty is "
                   "carried into the other intervals (default Ctm: the cross-port leakage, "
                   "which a plant file sets to 0); 'none': hold them exactly")
    u.add_argument("--conditional-intervals", action="store_true",
                   help="do not propagate the held parameters' prior uncertainty: the intervals "
                   "are then conditional on the held values (listed in conditional_on, and a "
                   "warning in the verdict)")
    u.add_argument("--prefix-s", type=float, default=0.3, metavar="S",
                   help="commands before each segment run through the valve model to rebuild "
                   "the spool state (default 0.3 s)")
    options.add_quiet(q)
    q.set_defaults(func=identify_main)
