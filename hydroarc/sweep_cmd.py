"""``hydroarc sweep``: a thin CLI over :func:`tuning.sweep.sweep_grid` (and, with
``--distributed``, :func:`tuning.distributed.evaluate_points_distributed`)."""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from hydroarc_jax import gains_files, input_limits, plant_files
from hydroarc_jax.controllers.registry import gain_names, gain_specs
from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import EXPERIMENT_NAMES
from tuning import sweep_spec as sw

from . import options, outputs

# The grid specs and their checks (tuning.sweep_spec) need no JAX: --help, argument and input
# errors answer before JAX starts; the evaluation is imported when the sweep runs.


def _names_text(controller: str) -> str:
    specs = gain_specs(controller)
    zero = [n for n, g in specs.items() if g.zero_ok]
    return (f"{', '.join(gain_names(controller))}" + (f" ({', '.join(zero)} may be 0)" if zero else ""))

DESCRIPTION = f"""\
Evaluate a cartesian grid of gains in closed loop on the truth plant (the plant file's valve,
friction, saturation, sensor noise) over a batch of scenarios (payloads x experiments x noise seeds),
in vmapped chunks sharded over the available devices (jax.sharding).

Grid syntax: --grid NAME=START:STOP:COUNT gives COUNT evenly spaced values from START to
STOP, both included (numpy.linspace); START < STOP, COUNT >= 2. Repeat --grid for more axes
(the grid is their cartesian product). --fixed NAME=VALUE holds a gain at one value; every
other gain comes from --gains (default: the bundled gains, the paper's for the ARC).
Names (every other gain must be > 0): arc1/arc2: {_names_text("arc1")};
pid: {_names_text("pid")}. gamma<i> is the adaptation rate of theta<i>.

Writes DIR/sweep.csv (one row per grid point: its gains and the metrics aggregated over the
scenarios: mean/max of the max and RMS tracking errors in m, peak valve command in V,
saturated share, pressure extremes in Pa, diverged share), DIR/sweep.json (the same plus
the grid, the scenarios, the best point and its full gains, the paper's point evaluated on
the same scenarios, timing), DIR/best_gains.json (the best point as a gains file, marked
not validated), and heatmaps of 2-D slices (DIR/heatmap_A_B.png; other axes held
at the best point) with the best point (star) and the paper's point (circle) marked. The best
point is the lowest --rank-by among points where no scenario diverged.
Exit codes: 0 ok; 1 every grid point diverged in some scenario (files still written);
2 bad input (nothing written)."""

EXAMPLE = """\
example:
  hydroarc sweep --controller arc1 --grid kp=5:40:8 --grid k2s=5:40:8 --fixed k3s=19 \\
      --payloads-kg 0,15,30,45 --experiments fast-p2p --out sweep_out"""


def register(sub):
    p = sub.add_parser(
        "sweep", help="evaluate a grid of gains over payloads and experiments (heatmaps)",
        description=DESCRIPTION, epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    options.add_controller(p, help="controller whose gains are swept (default: arc1)")
    p.add_argument("--grid", action="append", default=[], metavar="NAME=START:STOP:COUNT",
                   help="a grid axis (repeatable; at least one)")
    p.add_argument("--fixed", action="append", default=[], metavar="NAME=VALUE",
                   help="hold a gain at a value (repeatable)")
    p.add_argument("--gains", metavar="FILE",
                   help="gains JSON the grid is put into (default: the bundled gains)")
    options.add_params(p, "plant parameter JSON, e.g. from 'hydroarc identify' (default: bundled)")
    options.add_payloads(p, sw.DEFAULT_PAYLOADS_KG, "comma-separated payloads in kg")
    p.add_argument("--experiments", default=",".join(sw.DEFAULT_EXPERIMENTS),
                   help=f"comma-separated, of {', '.join(EXPERIMENT_NAMES)}, FILE.json:NAME or "
                        "FILE.csv (default: %(default)s)")
    options.add_seeds(p, 1, "noise seeds 0..N-1 per scenario, common to every point (default: 1)")
    p.add_argument("--chunk-size", type=int, default=32, metavar="N",
                   help="grid points per device per vmapped call; bounds memory (default: 32)")
    p.add_argument("--rank-by", default=sw.DEFAULT_RANK_BY,
                   help="aggregated metric that picks the best point (default: %(default)s)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="simulate only the first SECONDS of each experiment (quick check)")
    options.add_no_plots(p, "the heatmaps")
    options.add_out(p)
    _add_distributed_arguments(p)
    p.set_defaults(func=cmd_sweep)


def _parse(args):
    """Every check that can fail on input, before any computation or file."""
    ctrl = args.controller
    grid, fixed = {}, {}
    for text in args.grid:
        _check_count_text(text)
        name, axis = sw.parse_grid_spec(text, ctrl)
        if name in grid:
            raise InputError(f"{name} given twice", field=f"--grid {text}")
        grid[name] = axis
    for text in args.fixed:
        name, v = sw.parse_fixed_spec(text, ctrl)
        if name in fixed:
            raise InputError(f"{name} given twice", field=f"--fixed {text}")
        fixed[name] = v
    sw.check_grid(ctrl, grid, fixed)
    payloads = options.parse_payloads(args.payloads_kg, args.allow_payload_outside,
                                      prog="hydroarc sweep")
    experiments = sw.check_experiments(input_limits.list_items(args.experiments,
                                                               "--experiments"))
    sw.check_rank_by(args.rank_by, experiments)
    input_limits.check_count(args.seeds, "--seeds", input_limits.MAX_SEEDS,
                             reason="noise seeds per scenario")
    args.duration = input_limits.check_duration(args.duration)
    input_limits.check_count(args.chunk_size, "--chunk-size", input_limits.MAX_CHUNK_SIZE,
                             reason="memory grows with it")
    points = math.prod(len(a) for a in grid.values())
    input_limits.check_count(points, "--grid", input_limits.MAX_GRID_POINTS,
                             reason="points of the grid, the product of the COUNTs; split the sweep")
    rollouts = points * len(payloads) * len(experiments) * args.seeds
    input_limits.check_count(rollouts, "--grid", input_limits.MAX_SWEEP_ROLLOUTS,
                             reason="rollouts: points x payloads x experiments x seeds")
    params = plant_files.load_params(args.params)
    base = gains_files.load_gains(args.gains, ctrl)[1] if args.gains else None
    note = gains_files.controller_note(args.gains, ctrl)
    if note:
        print(f"hydroarc sweep: note: {note}", file=sys.stderr)
    out = outputs.check_folder(args.out, inputs=(args.params, args.gains), files=SWEEP_FILES)
    return grid, fixed, payloads, experiments, params, base, out


#: The files of a sweep (preflight).
SWEEP_FILES = ("sweep.csv", "sweep.json", "best_gains.json")


def _check_count_text(text: str) -> None:
    """The COUNT of NAME=START:STOP:COUNT within the limit, before numpy allocates it."""
    count = text.rpartition(":")[2].strip()
    if count.isdigit() and int(count) > input_limits.MAX_GRID_POINTS:
        raise InputError(f"count {count} is more than {input_limits.MAX_GRID_POINTS} (the limit "
                         f"of grid points of one sweep)", field=f"--grid {text}")


def _divergence_summary(res) -> str:
    """'N of M rollouts diverged (cause: count, ...)' from the per-scenario metrics."""
    from hydroarc_jax.rollout import DIVERGED_CAUSES

    counts, total = {}, 0
    for m in res.raw.values():
        d = np.asarray(m.diverged).ravel()
        total += d.size
        causes = np.asarray(getattr(m, "diverged_cause", np.zeros_like(d))).ravel()
        for c in causes[d.astype(bool)]:
            counts[int(c)] = counts.get(int(c), 0) + 1
    n = sum(counts.values())
    parts = ", ".join(f"{DIVERGED_CAUSES.get(c, c)}: {k}" for c, k in sorted(counts.items()))
    return f"{n} of {total} rollouts diverged" + (f" ({parts})" if parts else "")


def cmd_sweep(args) -> int:
    grid, fixed, payloads, experiments, params, base, out = _parse(args)
    from tuning import distributed as dist
    from tuning import sweep
    from tuning.sweep_report import write_sweep_outputs

    if args.distributed:  # before any JAX computation
        dist.initialize(dist.config_from_args(args))
    if not args.distributed or dist.is_main_process():  # the process that writes
        outputs.claim("hydroarc sweep", out, inputs=(args.params, args.gains),
                      files=SWEEP_FILES)
    n = 1
    for a in grid.values():
        n *= len(a)
    print(f"sweep: {n} points x {len(payloads)} payloads x {len(experiments)} experiments x "
          f"{args.seeds} seeds = {n * len(payloads) * len(experiments) * args.seeds} rollouts",
          file=sys.stderr)
    settings = sweep.SweepConfig(payloads_kg=tuple(payloads), experiments=tuple(experiments),
                                 seeds=tuple(range(args.seeds)), duration=args.duration,
                                 chunk_size=args.chunk_size, rank_by=args.rank_by,
                                 allow_payload_outside=args.allow_payload_outside,
                                 # the params file's structure (valve order), as simulate
                                 config=plant_files.plant_config_from_params(args.params))
    res = sweep.sweep_grid(args.controller, grid, fixed, params=params, base_gains=base,
                           settings=settings, progress=True,
                           evaluate=dist.evaluate_points_distributed if args.distributed else None)
    if args.distributed and not dist.is_main_process():
        return 0  # every process holds the gathered result; process 0 writes it
    paths = write_sweep_outputs(res, out, params_file=args.params, plots=not args.no_plots)
    b = res.best_index
    key = res.rank_by
    best = ", ".join(f"{k}={v:.6g}" for k, v in res.best_point().items())
    t = res.timing
    print(f"best ({key}): {best}: {key} = {res.metrics[key][b]:.6g}, diverged share "
          f"{res.metrics['diverged_fraction'][b]:.3g}")
    print(f"paper's point: {key} = {res.reference_metrics[key]:.6g}, diverged share "
          f"{res.reference_metrics['diverged_fraction']:.3g}")
    print(f"{t['n_rollouts']} rollouts in {t['wall_s']:.1f} s on {t['n_devices']} device(s) "
          f"(compile included)")
    print("wrote " + ", ".join(str(p) for p in paths))
    all_diverged = bool((res.metrics["diverged_fraction"] > 0).all())
    print(_divergence_summary(res))
    if all_diverged:
        print(f"hydroarc sweep: every grid point diverged in at least one scenario "
              f"({_divergence_summary(res)}); the files are written, see {out}/sweep.csv",
              file=sys.stderr)
    return 1 if all_diverged else 0


def _add_distributed_arguments(parser) -> None:
    """The ``--distributed`` flags of a subcommand."""
    g = parser.add_argument_group(
        "distributed (jax.distributed)",
        "run the same command in every process; each evaluates its share of the grid and "
        "process 0 writes the outputs. Unset values come from JAX_COORDINATOR_ADDRESS, "
        "JAX_NUM_PROCESSES, JAX_PROCESS_ID, else from JAX's cluster detection (SLURM, MPI...)")
    g.add_argument("--distributed", action="store_true",
                   help="split the grid across jax.distributed processes and gather one result")
    g.add_argument("--coordinator", metavar="HOST:PORT", default=None,
                   help="address of process 0's coordinator service")
    g.add_argument("--num-processes", type=int, metavar="N", default=None,
                   help="number of processes in the run")
    g.add_argument("--process-id", type=int, metavar="I", default=None,
                   help="this process's index, 0 .. N-1")
    g.add_argument("--distributed-timeout", type=int, metavar="SECONDS", default=300,
                   help="how long to wait for every process to join (default: %(default)s)")
