"""``hydroarc pipeline``: the whole job (identify, tune, validate, export, compare, report)."""

from __future__ import annotations


from hydroarc_jax import input_limits
from hydroarc_jax.errors import InputError

from . import options, outputs


def register(sub):
    from tuning.config import METHODS

    from .pipeline import EXPORT_FORMATS
    from .pipeline_config import CONFIG_FILE, PipelineConfig

    d = PipelineConfig()
    dflt = lambda v: f" (default: {v})"
    p = sub.add_parser(
        "pipeline",
        help="the whole job: identify from logs, tune, validate, export, report",
        description="Identify the plant from constant-velocity CSV logs (default: the bundled "
        "synthetic set), tune the controller on the identified plant from the gains the "
        "machine runs (--init; default: the controller's bundled gains, the paper's for "
        "ARC1), judge the gains with the acceptance gate against the gains the machine runs "
        "today (--reference; default: the start) on held-out payloads, unseen seeds, "
        "full-length moves and the valve bandwidth -30/0/+30 %, export validated gains for a "
        "real-time target, and compare tuned against reference gains. Writes OUT/report.md, "
        f"OUT/{CONFIG_FILE} (the settings the run used: --config repeats it) and each stage's "
        "files under OUT/identify, OUT/tune, OUT/export. Every option can come from a TOML "
        "file (--config; the keys are the options' names with _ for -); an option given on "
        "the command line overrides it. Exit code 1 if the tuned gains fail the gate "
        "(nothing is exported then), 2 on bad input.")
    p.add_argument("logs", nargs="*", default=None,
                   help="CSV logs or folders (default: bundled data/logs)")
    p.add_argument("--config", metavar="FILE",
                   help=f"TOML file with any of the options below (e.g. OUT/{CONFIG_FILE} of "
                        "an earlier run); unknown keys are refused")
    from hydroarc_jax.controllers.registry import CONTROLLERS

    p.add_argument("--controller", choices=(*CONTROLLERS, "auto"), default=None,
                   help="the controller to tune; auto: tune ARC1 and ARC1-V from the machine's "
                        "ARC1 gains, both judged against the same reference, and keep the "
                        "validated one with the lower held-out objective (the report says "
                        "why)" + dflt(d.controller))
    p.add_argument("--init", metavar="GAINS",
                   help="gains.json the search starts from: the gains the machine runs "
                        "(default: the controller's bundled gains; ARC1: the paper's)")
    p.add_argument("--reference", metavar="GAINS",
                   help="gains.json the acceptance gate and the relative training limits "
                        "judge against: the gains the machine runs today (default: --init)")
    p.add_argument("--candidates", metavar="GAINS,...",
                   help="other starting points, e.g. data/gains_arc1_tuned.json: evaluated "
                        "with the start on the training batch, the search starts from the "
                        "best (feasible first); only their tuned gains are used (default: "
                        "none)")
    p.add_argument("--accept", metavar="FILE",
                   help="acceptance spec of the gate (default: the bundled "
                        "data/acceptance.json); the training limits are derived from it")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="tuning method (see hydroarc tune --help)" + dflt(d.method))
    p.add_argument("--iterations", type=int, default=None,
                   help="CMA-ES generations (cma, hybrid) or Adam steps (adam)"
                        + dflt(d.iterations))
    p.add_argument("--popsize", type=int, default=None,
                   help="CMA-ES population" + dflt(d.popsize))
    p.add_argument("--sigma0", type=float, default=None,
                   help="CMA-ES initial step in log-gain space" + dflt(d.sigma0))
    p.add_argument("--cma-seed", type=int, default=None, help="CMA-ES seed" + dflt(d.cma_seed))
    p.add_argument("--tune", metavar="NAMES", default=None,
                   help="gains to tune, comma-separated" + dflt(",".join(d.tune)))
    options.add_horizon(p, None, "tuning horizon: the first S seconds of each experiment"
                        + dflt(d.horizon_s))
    p.add_argument("--horizons", metavar="EXP=S|full,...", default=None,
                   help="per-experiment horizons" + dflt(d.horizons))
    p.add_argument("--payloads-kg", default=None, metavar="KG,...",
                   help="tuning payloads, comma-separated (default: the acceptance spec's "
                        "payload grid, the gate's: every cell it judges is trained on)")
    options.add_allow_payload(p)
    p.add_argument("--experiments", default=None,
                   help="tuning experiments" + dflt(",".join(d.experiments)))
    p.add_argument("--seeds", type=int, default=None, metavar="N",
                   help="noise seeds per scenario" + dflt(d.seeds))
    p.add_argument("--formats", default=None,
                   help=f"export formats ({', '.join(EXPORT_FORMATS)}; c-controller: the "
                        "generated C99 controller, a folder)" + dflt(",".join(d.formats)))
    p.add_argument("--resume", action="store_true", default=None,
                   help="continue an interrupted tuning from OUT/tune/checkpoint.json")
    p.add_argument("--force", action="store_true", default=None,
                   help="tune even when the identification verdict is 'failed' (a warning "
                        "then); without it the pipeline stops after OUT/identify and exits 1")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder" + dflt(d.out))
    p.set_defaults(func=cmd_pipeline)


def _names(text, flag):
    if text is None:
        return None
    return tuple(input_limits.list_items(text, flag))


def config_from_args(args):
    """The run's :class:`~hydroarc.pipeline_config.PipelineConfig`: ``--config`` (or the
    defaults) with every option given on the command line put over it."""
    from .pipeline import resolve_config

    payloads = None
    if args.payloads_kg is not None:
        payloads = tuple(options.parse_payloads(args.payloads_kg, args.allow_payload_outside,
                                                prog="hydroarc pipeline"))
    return resolve_config(
        args.config, logs=tuple(args.logs) if args.logs else None, out=args.out,
        controller=args.controller, init=args.init, reference=args.reference,
        candidates=_names(args.candidates, "--candidates"), accept=args.accept,
        method=args.method, iterations=args.iterations, popsize=args.popsize,
        sigma0=args.sigma0, cma_seed=args.cma_seed, tune=_names(args.tune, "--tune"),
        horizon_s=args.horizon_s, horizons=args.horizons, payloads_kg=payloads,
        experiments=_names(args.experiments, "--experiments"), seeds=args.seeds,
        formats=_names(args.formats, "--formats"), resume=args.resume, force=args.force,
        allow_payload_outside=args.allow_payload_outside or None)


def cmd_pipeline(args) -> int:
    from .pipeline import check_config, run_pipeline

    cfg = config_from_args(args)
    check_config(cfg)  # every named file read and checked before anything is written
    args.out, args.logs = cfg.out, list(cfg.logs)
    outputs.claim_pipeline(cfg.out, args)  # output preflight, folder lock, manifest
    from .tune_cmd import configure_devices

    configure_devices(None)  # one CPU device per core for the tuning's sharded batches
    res = run_pipeline(config=cfg)
    return 0 if res.validated else 1
