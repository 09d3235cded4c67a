"""``hydroarc verify``: a thin CLI over :func:`hydroarc_jax.c_controller.verify.verify_c_export`."""

from __future__ import annotations

import argparse
import sys

HELP = "check a C export against the JAX closed loop (compile, run, compare)"

DESCRIPTION = """\
Check a C controller export (hydroarc export GAINS --format c-controller --out DIR) on this
machine: compile DIR/hydroarc_controller.c with the system's C compiler ($CC, cc, gcc or
clang; -std=c99 -O2), then run one experiment twice from the same start with the same sensor
noise: the JAX closed loop the export was generated from, and the compiled C controller
driving the same JAX plant (the export's nominal plant with a first-order valve and
friction). Both controllers see the noisy readings, so the check covers the velocity
estimator, the reference filter and the law as the target runs them.

Prints the largest difference of the command (V) and of the position (m); exit 0 when both
are within the tolerances, 1 when either is above, 2 for bad input (not an export, no
compiler, a compiler error). The JAX loop is written to DIR/verify_replay.csv (or --replay):
t, x_des, x, v, p1, p2, u, one row per sample, where x, v, p1, p2 are the RAW READINGS the
controller saw (noise included, not the true states) and u is the JAX command. The export's
main.c replays it ('make replay && ./replay verify_replay.csv' prints the C's commands); replayed
open loop, without the plant, rounding differences grow through the adaptation, so compare a
replay with a tolerance over its first few hundred samples only (docs/deploy.md)."""

EXAMPLE = """\
examples:
  hydroarc verify firmware/ctrl
  hydroarc verify firmware/ctrl --experiment sine --payload-kg 45 --seed 3"""


#: The defaults of hydroarc_jax.c_controller.verify (TOL_U_V, TOL_X_M), spelled here so that
#: registering the command imports no JAX; tests/test_verify.py checks they agree.
DEFAULT_TOL_U_V = 1e-6
DEFAULT_TOL_X_M = 1e-6


def register(sub):
    p = sub.add_parser("verify", help=HELP, description=DESCRIPTION, epilog=EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", metavar="DIR", help="a c-controller export folder")
    p.add_argument("--experiment", default="fast-p2p",
                   help="the experiment to run (default: fast-p2p)")
    p.add_argument("--payload-kg", type=float, default=0.0, help="payload, kg (default 0)")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="run only the first SECONDS of the experiment")
    p.add_argument("--cc", default=None, help="C compiler (default: $CC, cc, gcc, clang)")
    p.add_argument("--tol-u", type=float, default=DEFAULT_TOL_U_V, metavar="VOLTS",
                   help=f"largest command difference that passes (default "
                   f"{DEFAULT_TOL_U_V:g} V)")
    p.add_argument("--tol-x", type=float, default=DEFAULT_TOL_X_M, metavar="METRES",
                   help=f"largest position difference that passes (default "
                   f"{DEFAULT_TOL_X_M:g} m)")
    p.add_argument("--replay", default="", metavar="FILE",
                   help="where to write the replay file (default DIR/verify_replay.csv)")
    p.set_defaults(func=cmd_verify)


def cmd_verify(args) -> int:
    from hydroarc_jax.c_controller.verify import verify_c_export
    from hydroarc_jax.errors import InputError

    for name in ("tol_u", "tol_x"):
        v = getattr(args, name)
        if not v >= 0:
            raise InputError(f"must be >= 0, got {v!r}", field="--" + name.replace("_", "-"))
    if args.duration is not None and not args.duration > 0:
        raise InputError(f"must be > 0, got {args.duration!r}", field="--duration")
    res = verify_c_export(args.folder, experiment=args.experiment, payload_kg=args.payload_kg,
                          seed=args.seed, duration_s=args.duration, cc=args.cc,
                          tol_u=args.tol_u, tol_x=args.tol_x, replay_file=args.replay)
    print(res.summary())
    if res.replay_file is not None:
        print(f"replay of the JAX loop (raw readings, noise included): {res.replay_file}",
              file=sys.stderr)
    return 0 if res.passed else 1
