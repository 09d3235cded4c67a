"""``hydroarc pipeline``: the whole job (identify, tune, validate, export, compare, report)."""

from __future__ import annotations

import argparse

from hydroarc_jax.io import InputError

from . import options, outputs


def register(sub):
    from tuning.config import METHODS

    from .pipeline import DEMO_OPTIMISER, DEMO_SCENARIOS

    p = sub.add_parser(
        "pipeline",
        help="the whole job: identify from logs, tune, validate, export, report",
        description="Identify the plant from constant-velocity CSV logs (default: the bundled "
        "synthetic set), tune the controller on the identified plant over a payload batch "
        "(CMA-ES by default, standstill and valve-activity limits as constraints), judge the "
        "gains with the acceptance gate (held-out payloads 0-45 kg, unseen seeds, full-length "
        "moves, valve bandwidth -30/0/+30 %%), export validated gains for a real-time target, "
        "and compare tuned against initial gains. Writes OUT/report.md and each stage's files "
        "under OUT/identify, OUT/tune, OUT/export. Exit code 1 if the tuned gains fail the "
        "gate (nothing is exported then), 2 on bad input.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("logs", nargs="*", help="CSV logs or folders (default: bundled data/logs)")
    options.add_controller(p)
    p.add_argument("--method", choices=METHODS, default=DEMO_OPTIMISER.method,
                   help="tuning method (see hydroarc tune --help)")
    p.add_argument("--iterations", type=int, default=DEMO_OPTIMISER.iterations,
                   help="CMA-ES generations (cma, hybrid) or Adam steps (adam)")
    options.add_horizon(p, DEMO_SCENARIOS.horizon_s,
                        "tuning horizon: the first SECONDS of each experiment")
    options.add_payloads(p, DEMO_SCENARIOS.payloads_kg, "tuning payloads, comma-separated")
    p.add_argument("--experiments", default=",".join(DEMO_SCENARIOS.experiments),
                   help="tuning experiments")
    options.add_seeds(p, len(DEMO_SCENARIOS.seeds), "noise seeds per scenario")
    p.add_argument("--formats", default="json,toml,c-header",
                   help="export formats (json, toml, c-header, csv)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted tuning from OUT/tune/checkpoint.json")
    p.add_argument("--force", action="store_true",
                   help="tune even when the identification verdict is 'failed' (a warning "
                        "then); without it the pipeline stops after OUT/identify and exits 1")
    options.add_out(p, required=False, default="out/pipeline")
    p.set_defaults(func=cmd_pipeline)


def cmd_pipeline(args) -> int:
    from .pipeline import EXPORT_FORMATS, run_pipeline

    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    bad = [f for f in formats if f not in EXPORT_FORMATS]
    if bad:
        raise InputError(f"unknown export format(s) {bad}; valid: {', '.join(EXPORT_FORMATS)}",
                         field="--formats")
    if args.iterations < 1:
        raise InputError("must be >= 1", field="--iterations")
    if not args.horizon_s > 0:
        raise InputError("must be > 0", field="--horizon-s")
    outputs.claim_pipeline(args.out, args)  # output preflight, folder lock, manifest
    from .tune_cmd import configure_devices

    configure_devices(None)  # one CPU device per core for the tuning's sharded batches
    res = run_pipeline(args.logs or None, args.out, controller=args.controller,
                       iterations=args.iterations, horizon_s=args.horizon_s,
                       payloads_kg=options.parse_payloads(args.payloads_kg,
                                                          args.allow_payload_outside,
                                                          prog="hydroarc pipeline"),
                       seeds=args.seeds,
                       experiments=[e.strip() for e in args.experiments.split(",") if e.strip()],
                       formats=formats, resume=args.resume, method=args.method,
                       force=args.force)
    return 0 if res.validated else 1
