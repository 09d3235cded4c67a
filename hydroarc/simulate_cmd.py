"""CLI subcommands of the core: ``simulate`` and ``compare``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hydroarc_jax import gains_files, input_limits, jsonfiles, params_verdict, plant_files
from hydroarc_jax.compare import CONTROLLERS, LABELS, PAPER_CASES
from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import EXPERIMENT_NAMES

from . import options, outputs

# The simulation (JAX) and the figures (matplotlib) are imported by the commands, not here:
# `hydroarc simulate --help` and an argument error answer without starting either.


def register(sub):
    p = sub.add_parser(
        "simulate",
        help="simulate one experiment in closed loop and write summary, CSV and figure",
        description="Simulate the truth plant (the plant file's valve, friction, sensor noise; "
        "the valve order and RK4 sub-steps of its 'model' block when identify wrote one) under a "
        "controller on one of the paper's experiments. Writes DIR/summary.json (errors in m, "
        "valve command in V, pressures in Pa, diverged flag and step), DIR/rollout.csv (one "
        "row per 1 ms sample) and DIR/tracking.png (error, pressures, command, estimates). "
        "Exit code 1 if the rollout diverged (the files are still written), 2 on bad input.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    options.add_controller(p)
    p.add_argument("--experiment", default="slow-p2p", type=options.experiment_name,
                   help=f"the paper's trajectories ({', '.join(EXPERIMENT_NAMES)}; spec section "
                        "4), FILE.json:NAME (your experiments file: point-to-point moves with "
                        "speed, acceleration and dwell, see docs/your_machine.md) or FILE.csv "
                        "(time s, desired position m)")
    p.add_argument("--payload-kg", type=float, default=None,
                   help="payload at the arm's end, kg (rated 0..45 kg; default: the parameter "
                   "file's payload_kg, 0 for the bundled plant)")
    options.add_allow_payload(p)
    options.add_params(p)
    p.add_argument("--gains", help="gains JSON (default: the paper's ARC set / classical PID)")
    options.add_seed(p)
    options.add_duration(p, "simulate only the first SECONDS of the experiment")
    options.add_out(p)
    p.set_defaults(func=cmd_simulate)

    c = sub.add_parser(
        "compare",
        help="the paper's comparison: ARC1, ARC2, PID on its four experiments",
        description="Run slow-p2p at 0 and 45 kg, fast-p2p at 0 kg and sine at 45 kg for "
        "arc1, arc1v (the valve-aware ARC1-V), arc2 and pid (--controllers) on the truth "
        "plant. Writes DIR/comparison.json (a list of summary records), DIR/comparison.md "
        "(a summary table, our numbers beside the paper's statements, whether "
        "ARC1 <= ARC2 < PID holds, ARC1-V against ARC1) and one figure per experiment.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    options.add_params(c)
    c.add_argument("--controllers", default=",".join(CONTROLLERS),
                   help="comma-separated controllers to compare, in this order")
    c.add_argument("--arc-gains", help="gains JSON for arc1/arc2 (default: the paper's)")
    c.add_argument("--arc1v-gains", help="gains JSON for arc1v/arc2v (default: the bundled, "
                   "tuned data/gains_arc1v.json)")
    c.add_argument("--pid-gains", help="gains JSON for pid (default: classical PID+FF)")
    c.add_argument("--experiments", default=None,
                   help="compare on these experiments instead of the paper's four cases: "
                        "comma list of bundled names, FILE.json:NAME or FILE.csv, each at its "
                        "paper payloads (a user's experiment: at 0 and 45 kg)")
    options.add_seed(c)
    options.add_duration(c, "simulate only the first SECONDS of each experiment (quick check)")
    options.add_out(c)
    c.set_defaults(func=cmd_compare)


#: The files of each command (preflight).
SIMULATE_FILES = ("summary.json", "rollout.csv", "tracking.png")
COMPARE_FILES = ("comparison.json", "comparison.md")


def _payload(args, params, prog: str) -> float:
    """--payload-kg, else the parameter file's payload_kg (it used to be ignored silently);
    both given and different: the flag wins, with a note."""
    if args.payload_kg is None:
        value = float(params.payload_kg)
    else:
        value = args.payload_kg
        if args.params and float(params.payload_kg) != float(value):
            print(f"{prog}: note: --payload-kg {value:g} replaces payload_kg = "
                  f"{params.payload_kg:g} kg of {args.params}", file=sys.stderr)
    if args.payload_kg is not None:
        return options.parse_payloads(repr(float(value)), args.allow_payload_outside,
                                      "--payload-kg", prog)[0]
    try:
        return options.parse_payloads(repr(value), args.allow_payload_outside, "payload_kg",
                                      prog)[0]
    except InputError as e:
        raise InputError(e.message,
                         args.params or jsonfiles.data_path(plant_files.DEFAULT_PARAMS_FILE),
                         "payload_kg") from None


def _status_warnings(args, prog: str) -> None:
    """A params file whose identification verdict is not ok is simulated (a simulation is how
    one looks at what a fit got wrong), with its verdict and reasons as a warning."""
    if args.params is not None:
        for w in params_verdict.check_params_status(args.params, force=True):
            print(f"{prog}: warning: {w}", file=sys.stderr)


def _plant_config(args, prog: str):
    """The truth plant's structure from the params file's ``model`` block (valve order and
    RK4 sub-steps identify selected); a measurement delay there is noted, not simulated."""
    _status_warnings(args, prog)
    if args.params is None:
        return plant_files.plant_config_from_params(None)
    model = plant_files.model_block(args.params)
    if model.get("delay_samples"):
        print(f"{prog}: note: {args.params} records a measurement delay of "
              f"{model['delay_samples']} sample(s) (model.delay_samples): a property of the "
              "logger, not simulated", file=sys.stderr)
    return plant_files.plant_config_from_params(args.params)


def diverged_message(prog: str, s: dict) -> str:
    cause = s.get("diverged_cause_text", "")
    return (f"{prog}: the rollout diverged at step {s['diverged_step']} (t = "
            f"{s['diverged_step'] * s['Ts_s']:.3f} s{', ' + cause if cause else ''}); the state "
            f"was frozen there, the outputs are written")


def cmd_simulate(args) -> int:
    # Validate every input, and the output folder, before any computation.
    prog = "hydroarc simulate"
    input_limits.check_seed(args.seed)
    duration = input_limits.check_duration(args.duration)
    params = plant_files.load_params(args.params)
    config = _plant_config(args, prog)
    payload = _payload(args, params, prog)
    gains = gains_files.load_gains(args.gains, args.controller)[1] if args.gains else None
    note = gains_files.controller_note(args.gains, args.controller)
    if note:
        print(f"{prog}: note: {note}", file=sys.stderr)
    outputs.claim(prog, args.out, inputs=(args.params, args.gains), files=SIMULATE_FILES,
                  lock=False)
    from hydroarc_jax.plots import save_figure, series_to_csv, tracking_figure
    from hydroarc_jax.simulate import simulate

    res = simulate(args.controller, args.experiment, payload, params=params,
                   gains=gains, seed=args.seed, duration=duration, config=config)
    res.summary["params_file"] = str(
        args.params or jsonfiles.data_path(plant_files.DEFAULT_PARAMS_FILE))
    res.summary["gains_file"] = str(
        args.gains or jsonfiles.data_path(gains_files.DEFAULT_GAINS_FILES[args.controller]))
    out = Path(args.out)
    title = f"{args.controller}, {args.experiment}, payload {payload:g} kg"
    save_figure(tracking_figure({args.controller: res.series}, title), out / "tracking.png")
    jsonfiles.write_atomic(out / "rollout.csv", series_to_csv(res.series))
    jsonfiles.write_atomic(out / "summary.json", jsonfiles.dumps(res.summary))
    s = res.summary
    print(f"{title}: max error {s['max_error_m']*1e3:.3f} mm, RMS {s['rms_error_m']*1e3:.3f} mm, "
          f"max |u| {s['max_abs_u_V']:.2f} V -> {out}/")
    print(f"  truth plant: {s['truth_plant']}")
    if s["diverged"]:
        print(diverged_message(prog, s), file=sys.stderr)
        return 1
    return 0


def cmd_compare(args) -> int:
    prog = "hydroarc compare"
    input_limits.check_seed(args.seed)
    args.duration = input_limits.check_duration(args.duration)
    params = plant_files.load_params(args.params)
    config = _plant_config(args, prog)  # the file's structure (valve order), as simulate
    if params.payload_kg:
        print(f"{prog}: note: each case sets its own payload; payload_kg = "
              f"{params.payload_kg:g} kg of {args.params} is not used", file=sys.stderr)
    from hydroarc_jax.controllers import CONTROLLER_NAMES

    controllers = tuple(dict.fromkeys(options.parse_names(args.controllers, CONTROLLER_NAMES,
                                                          "--controllers")))
    gains = {}
    if args.arc_gains:
        g = gains_files.load_gains(args.arc_gains, "arc1")[1]
        gains["arc1"] = gains["arc2"] = g
    if args.arc1v_gains:
        g = gains_files.load_gains(args.arc1v_gains, "arc1v")[1]
        gains["arc1v"] = gains["arc2v"] = g
    if args.pid_gains:
        gains["pid"] = gains_files.load_gains(args.pid_gains, "pid")[1]
    outputs.claim(prog, args.out,
                  inputs=(args.params, args.arc_gains, args.arc1v_gains, args.pid_gains),
                  files=COMPARE_FILES, lock=False)
    from tqdm import tqdm

    from hydroarc_jax.compare import comparison_markdown, run_comparison
    from hydroarc_jax.plots import save_figure, tracking_figure

    cases = PAPER_CASES
    if args.experiments is not None:
        from hydroarc_jax.experiments import get_experiment

        cases = tuple((e, float(pay))
                      for e in options.parse_experiments(args.experiments, "--experiments")
                      for pay in (get_experiment(e).paper_payloads_kg or (0.0, 45.0)))
    bar = tqdm(total=len(cases) * len(controllers), desc="compare", unit="run")

    def progress(rec):
        bar.set_postfix_str(f"{rec['experiment']} {rec['payload_kg']:g} kg {rec['controller']}")
        bar.update()

    records, series = run_comparison(params, gains, seed=args.seed, duration=args.duration,
                                     progress=progress, controllers=controllers, cases=cases,
                                     config=config)
    bar.close()
    out = Path(args.out)
    for (exp, payload), runs in series.items():
        fig = tracking_figure(runs, f"{exp}, payload {payload:g} kg")
        stem = Path(exp.replace(":", "-")).name  # a user's FILE.json:NAME -> FILE.json-NAME
        save_figure(fig, out / f"{stem}_{payload:g}kg.png")
    parts = []
    if {"arc1", "arc2"} & set(controllers):
        parts.append("ARC1/ARC2: " + (args.arc_gains or "the paper's ARC set (kp = k2s = k3s "
                                      "= 19, Gamma = diag(0.01, 0.15))"))
    if {"arc1v", "arc2v"} & set(controllers):
        parts.append("ARC1-V: " + (args.arc1v_gains or "the bundled tuned set "
                                   "data/gains_arc1v.json (validated by the held-out gate)"))
    if "pid" in controllers:
        parts.append("PID+FF: " + (args.pid_gains or
                                   "the classical procedure of controllers/pid.py"))
    note = "Gains: " + "; ".join(parts) + "."
    jsonfiles.write_atomic(out / "comparison.md", comparison_markdown(records, note, params))
    jsonfiles.write_atomic(out / "comparison.json", jsonfiles.dumps(records))
    for r in records:
        print(f"  {r['experiment']:9s} {r['payload_kg']:4g} kg {LABELS.get(r['controller'], r['controller']):7s}"
              f" max error {r['max_error_m'] * 1e3:7.3f} mm, RMS {r['rms_error_m'] * 1e3:6.3f} mm")
    print(f"wrote {out}/comparison.md, comparison.json and {len(series)} figures")
    diverged = [r for r in records if r["diverged"]]
    for r in diverged:
        print(f"{prog}: {r['controller']} on {r['experiment']} at {r['payload_kg']:g} kg "
              f"diverged at step {r['diverged_step']} ({r.get('diverged_cause_text', '')}); "
              f"see {out}/comparison.md", file=sys.stderr)
    return 1 if diverged else 0
