"""``hydroarc export``: a thin CLI over :func:`hydroarc_jax.export.export_gains`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hydroarc_jax import export as ex
from hydroarc_jax import input_limits, jsonfiles
from hydroarc_jax.errors import InputError

from . import outputs

DESCRIPTION = """\
Export a gains file (written by 'hydroarc tune', format of
hydroarc_jax.gains_files.save_gains) with everything a real-time target needs to run the
controller: the gains, Gamma, the theta bounds and initial estimates, w2, w3, Sc3, Sc4, Ts,
the reference filter (s + wf)^3 continuous (A, B) and zero-order-hold discretised at Ts (Ad,
Bd), the plant constants the controller uses (A1, A2, Vh1, Vh2, kq1, kq2, Ps, Pr, J0, geometry
a, b, L0, stroke, u_max), the derived scaled-model constants, units, provenance and the
validation flag.

The plant constants come from --params if given, else from the parameter file named in the
gains file's provenance.params_file, else from the bundled defaults. Numbers are written
exactly (shortest round-trip decimals): parsing the export gives the same float64 values as
the gains file, to the last bit.

Gains that are not validated ("validated": true missing, e.g. the bundled paper gains) are
refused with exit code 2 unless --force. Without --out the export goes to stdout; with --out
the file is written atomically (no half-written file, ever).
Formats: json; toml (parses with tomllib); c-header (C99 macros, compiles with
gcc -std=c99 -Wall -Werror); csv (section,name,index,value,unit,description); c-controller (a
folder: the generated C99 controller, its Makefile and replay example); st (a folder: the same
controller as an IEC 61131-3 Structured Text FUNCTION_BLOCK, LREAL throughout). The C header
and the CSV carry a summary of the validation record (validated, its sha256, the gate's
headline numbers); the record itself is written beside the file as NAME.validation.json, and
into a c-controller or st folder as export_record.json (with the gains, plant and sensor
settings 'hydroarc verify' rebuilds the JAX loop from). See docs/deploy.md."""

EXAMPLE = """\
examples:
  hydroarc export tuned/gains.json --format c-header --out firmware/hydroarc_gains.h
  hydroarc export data/gains_arc_paper.json --format toml --force
  hydroarc export tuned/gains.json --format c-controller --out firmware/ctrl
  hydroarc export tuned/gains.json --format st --out plc/axis1"""


def register(sub):
    p = sub.add_parser("export", help="export gains for a real-time target (json, toml, C, csv)",
                       description=DESCRIPTION, epilog=EXAMPLE,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("gains", metavar="GAINS.json", help="gains file to export")
    p.add_argument("--format", choices=ex.FORMATS + (C_CONTROLLER, ST), default=None,
                   help="output format (default: from the --out suffix .json/.toml/.h/.csv); "
                   "c-controller and st write a folder: the controller itself, in C99 or "
                   "IEC 61131-3 Structured Text")
    p.add_argument("--out", metavar="FILE", help="output file, or folder for c-controller "
                   "and st (default: stdout)")
    p.add_argument("--params", metavar="FILE",
                   help="plant parameter JSON (overrides the one named in the gains file)")
    p.add_argument("--ts", type=float, default=None, metavar="SECONDS",
                   help="control period Ts (default: the period the gains were tuned and "
                   "validated at, else 0.001); another period than the validated one is "
                   "refused unless --force, which marks the export not validated")
    p.add_argument("--force", action="store_true",
                   help="export gains that are not validated (the export records it)")
    p.set_defaults(func=cmd_export)


C_CONTROLLER = "c-controller"
ST = "st"
FOLDER_FORMATS = (C_CONTROLLER, ST)


def _export_c_controller(args) -> int:
    """``--format c-controller`` / ``st``: the generated controller (C99, or IEC 61131-3
    Structured Text) into the folder --out, with its export_record.json."""
    from hydroarc_jax.c_controller import (UnsupportedPrimitive, write_c_controller,
                                           write_st_controller)

    if args.out is None:
        raise InputError(f"{args.format} writes a folder: give --out DIR", field="--out")
    inp = ex.load_for_export(args.gains, args.params, args.ts, args.force)
    ex.check_c_float_range(ex.export_entries(inp.controller, inp.gains, inp.params, Ts=inp.Ts,
                                             validated=inp.validated, force=True))
    forced = bool(inp.force and not inp.validated)
    summary = ex.validation_summary(inp.validation) if inp.validation is not None else {}
    provenance = {**inp.source, "validated": inp.validated, "forced": forced,
                  **{f"validation_{k}": v for k, v in summary.items()}}
    record = {"validated": inp.validated, "forced": forced, "source": inp.source,
              "validation_summary": summary, "tuning_provenance": inp.provenance,
              "validation": inp.validation}
    write = write_c_controller if args.format == C_CONTROLLER else write_st_controller
    try:
        paths = write(args.out, inp.controller, inp.gains, inp.params, Ts=inp.Ts,
                      provenance=provenance, record=record)
    except UnsupportedPrimitive as e:  # a law this language cannot express: nothing written
        raise InputError(f"cannot export {inp.controller} as {args.format}: {e}",
                         field="--format") from None
    print(f"wrote {', '.join(str(p) for p in paths)} ({inp.controller}, Ts = {inp.Ts:g} s)",
          file=sys.stderr)
    return 0


def _preflight(args) -> None:
    """Before anything is read further or written: Ts within the limits (--ts, else the gains
    file's), and --out neither an input (the gains file, --params, the parameter file the
    gains name) nor unwritable. Sets ``args.ts`` to the checked value."""
    doc = jsonfiles.read_json(args.gains, "gains file")
    prov = doc.get("provenance") if isinstance(doc.get("provenance"), dict) else {}
    if args.ts is not None:
        args.ts = input_limits.check_control_period(args.ts, field="--ts")
    else:
        ts, where = ex.judged_period(doc)
        if ts is not None:
            args.ts = input_limits.check_control_period(ts, args.gains, where)
    inputs = [args.gains, args.params]
    ref = prov.get("params_file")
    if isinstance(ref, str) and ref and "\x00" not in ref:
        inputs += [Path(ref), Path(args.gains).parent / ref]
    if args.out is not None:
        if args.format in FOLDER_FORMATS:
            outputs.claim("hydroarc export", args.out, inputs=inputs, lock=False, manifest=False)
        else:
            outputs.check_file(args.out, inputs=inputs)


def cmd_export(args) -> int:
    fmt = args.format
    _preflight(args)
    if fmt in FOLDER_FORMATS:
        return _export_c_controller(args)
    if fmt is None:
        fmt = ex.SUFFIXES.get(Path(args.out).suffix.lower()) if args.out else None
        if fmt is None:
            raise InputError(f"give --format ({', '.join(ex.FORMATS)}); it cannot be "
                             f"inferred from --out", field="--format")
    text = ex.export_gains(args.gains, fmt, out=args.out, params_path=args.params, Ts=args.ts,
                           force=args.force)
    if args.out is None:
        sys.stdout.write(text)
    else:
        print(f"wrote {args.out} ({fmt})", file=sys.stderr)
    if args.force:
        print("hydroarc export: warning: exported with --force; check the 'validated' flag "
              "in the output", file=sys.stderr)
    return 0
