"""``hydroarc replay``: a thin wrapper over :func:`hydroarc.replay.replay`."""

from __future__ import annotations

import argparse
from pathlib import Path

from hydroarc_jax import gains_files, jsonfiles, plant_files
from hydroarc_jax.errors import InputError

from . import options, outputs

REPLAY_HELP = """\
Re-simulate logged closed-loop runs with the identified plant and the gains, and report how
well they fit: the check a commissioning engineer trusts. Each log needs the desired position
(column xd, e.g. xd[mm]) beside t, x, p1, p2 and u; the controller (--controller, with
--gains) tracks it on the plant of --params from the log's first measured state, with exact
sensors and no restart (a free run, unlike identify's multiple-shooting figures, which restart
every 0.5 s). Writes DIR/replay.json (per log and channel: NRMSE % = 100 RMS(replayed -
logged) / std(logged), RMS in SI) and DIR/replay_<log>.png (logged vs replayed position,
pressures and command). Exit 1 if a replay diverged, 2 on bad input."""

FILES = ("replay.json",)


def register(sub) -> None:
    p = sub.add_parser("replay", help="re-simulate logged closed-loop runs with the identified "
                       "plant and gains (free-run fit)", description=REPLAY_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+", metavar="LOG", help="closed-loop log files (with xd) or folders")
    options.add_params(p, help="identified plant params.json (default: the bundled plant)")
    p.add_argument("--gains", help="gains JSON of the controller that ran (default: the "
                   "controller's bundled set)")
    options.add_controller(p, help="the controller that ran (default arc1)")
    p.add_argument("--controller-params", metavar="FILE",
                   help="plant file the controller's nominal model was built from on the machine "
                   "(default: --params)")
    p.add_argument("--columns", metavar="NAME=COL,...",
                   help="map file column names to t, x, xd, p1, p2, u ... (as identify)")
    options.add_out(p)
    p.set_defaults(func=replay_main)


def replay_main(args) -> int:
    from identification.logs import load_logs, parse_column_map

    prog = "hydroarc replay"
    params = plant_files.load_params(args.params)
    model = plant_files.load_params(args.controller_params) if args.controller_params else None
    gains = gains_files.load_gains(args.gains, args.controller)[1]
    config = plant_files.plant_config_from_params(args.params)
    logs = load_logs(args.logs, params, parse_column_map(args.columns))
    for lg in logs:
        if lg.xd is None:
            raise InputError("no desired-position column xd (the position command the "
                                "controller tracked): replay needs it; map yours with --columns "
                                "NAME=xd", lg.path, field="xd")
    from identification.excitation import assign_ids

    assign_ids(logs)
    inputs = (*args.logs, args.params, args.gains, args.controller_params)
    outputs.claim(prog, args.out, inputs=[i for i in inputs if i], files=FILES, lock=False)
    from hydroarc_jax.plots import save_figure

    from .replay import replay

    out = Path(args.out)
    records = []
    diverged = False
    for lg in logs:
        res = replay(lg, params, gains, args.controller, controller_params=model, config=config)
        print(res)
        save_figure(res.figure(), out / f"replay_{lg.name.replace('/', '__')}.png")
        records.append(res.to_dict())
        diverged |= res.diverged
    doc = {"params": str(args.params or jsonfiles.data_path(plant_files.DEFAULT_PARAMS_FILE)),
           "gains": str(args.gains or jsonfiles.data_path(gains_files.DEFAULT_GAINS_FILES[args.controller])),
           "controller": args.controller, "replays": records}
    jsonfiles.write_atomic(out / "replay.json",
                         jsonfiles.dumps(jsonfiles.to_jsonable(doc, nonfinite_as_null=True)))
    print(f"wrote {out}/replay.json and {len(records)} figure(s)")
    return 1 if diverged else 0
