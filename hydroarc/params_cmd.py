"""``hydroarc params new`` and ``hydroarc params check``: describe your axis, then vet it."""

from __future__ import annotations

import argparse
import sys

HELP = "write a documented plant-file template, or check a plant file for implausible numbers"


def register(sub):
    from hydroarc_jax.templates import TEMPLATE_KINDS

    p = sub.add_parser(
        "params", help=HELP,
        description="Plant files describe your axis: its geometry kind (swing_arm: the "
        "paper's triangle; linear: the rod drives the load; table: a measured lever curve), "
        "the payload's lever arm, optional gravity, the cylinder, valve and friction. "
        "`params new` writes a complete template with every field's unit, meaning and "
        "plausible range beside it; `params check` says what is implausible before anything "
        "runs. See docs/your_machine.md.")
    ps = p.add_subparsers(dest="params_command", metavar="ACTION")
    n = ps.add_parser("new", help="write a documented template",
                      description="Write a complete plant file for a GEOMETRY axis: every "
                      "field with its unit, meaning and plausible range (the '_doc' objects; "
                      "the loader ignores keys starting with '_'), values that simulate with "
                      "the bundled gains. Edit it, then run `hydroarc params check`.",
                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    n.add_argument("--geometry", choices=TEMPLATE_KINDS, default="swing_arm",
                   help="the axis's geometry kind")
    n.add_argument("--out", required=True, help="the file to write (JSON)")
    n.set_defaults(func=cmd_new)
    c = ps.add_parser("check", help="check a plant file for implausible numbers",
                      description="Load FILE (exit 2 if it cannot be loaded: the message names "
                      "the field), then check that its numbers describe a plausible "
                      "servo-hydraulic axis: the stroke within the linkage, dead volumes "
                      "against the swept volumes, supply against return pressure, the valve's "
                      "bandwidth against the hydraulic natural frequency, the static load "
                      "against the cylinder's force. Exit 1 with the reasons, 0 if plausible.")
    c.add_argument("file", help="plant file (params.json)")
    c.add_argument("--ts", type=float, default=1e-3,
                   help="the controller's sample time, s (the resonance must stay below a "
                        "tenth of the sampling rate)")
    c.set_defaults(func=cmd_check)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def cmd_new(args) -> int:
    from hydroarc_jax.jsonfiles import dumps, write_atomic
    from hydroarc_jax.templates import params_template

    from . import outputs

    outputs.check_file(args.out)
    write_atomic(args.out, dumps(params_template(args.geometry)))
    print(f"wrote {args.out} (a {args.geometry} axis); edit it, then: hydroarc params check "
          f"{args.out}")
    return 0


def cmd_check(args) -> int:
    from hydroarc_jax.errors import InputError
    from hydroarc_jax.plant_files import load_params
    from hydroarc_jax.plausibility import check_plausibility, hydraulic_frequency_hz

    p = load_params(args.file)
    if not args.ts > 0:
        raise InputError("must be > 0", field="--ts")
    findings = check_plausibility(p, Ts=args.ts)
    f0 = hydraulic_frequency_hz(p, 0.5 * p.stroke, 0.0)
    print(f"{args.file}: a {p.axis.kind} axis, stroke {p.stroke:g} m, "
          f"{'gravity' if p.axis.gravity is not None else 'no gravity'}; hydraulic natural "
          f"frequency at mid stroke {f0:.3g} Hz (no payload), valve {p.valve_hz:g} Hz")
    if not findings:
        print("plausible")
        return 0
    for f in findings:
        print(f"implausible: {f}", file=sys.stderr)
    return 1
