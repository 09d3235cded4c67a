"""Command-line options shared by several subcommands: one flag name per concept.

Payloads, horizon, seeds, output folder, quiet, plots, params and gains files are defined
here once, so every subcommand spells and checks them the same way. Older spellings are
still accepted, with a deprecation warning on stderr (``DEPRECATED_FLAGS``).
"""

from __future__ import annotations

import argparse
import math
import sys

from hydroarc_jax import input_limits
from hydroarc_jax.controllers.registry import CONTROLLERS
from hydroarc_jax.errors import InputError
from hydroarc_jax.params import PAYLOAD_RANGE_KG

#: old spelling -> current spelling (accepted, with a warning).
DEPRECATED_FLAGS = {
    "--horizon": "--horizon-s",
    "--allow-any-payload": "--allow-payload-outside",
    "--no-plot": "--no-plots",
}


class _Deprecated(argparse.Action):
    """Store like the current flag, and say once which spelling to use instead."""

    def __init__(self, option_strings, dest, new_flag, store_const=None, **kw):
        self.new_flag = new_flag
        self.store_const = store_const
        if store_const is not None:
            kw["nargs"] = 0
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"{parser.prog}: warning: {option_string} is deprecated; use {self.new_flag}",
              file=sys.stderr)
        setattr(namespace, self.dest, self.store_const if self.store_const is not None else values)


def _alias(parser, new_flag: str, dest: str, store_const=None, type=None):
    old = next(o for o, n in DEPRECATED_FLAGS.items() if n == new_flag)
    parser.add_argument(old, dest=dest, action=_Deprecated, new_flag=new_flag,
                        store_const=store_const, type=type, help=argparse.SUPPRESS)


def add_controller(p, default: str = "arc1", help: str | None = None):
    p.add_argument("--controller", choices=tuple(CONTROLLERS), default=default,
                   help=help or "; ".join(f"{n}: {c.description}" for n, c in CONTROLLERS.items()))


def add_params(p, help: str = "plant params.json (default: the bundled paper plant)"):
    p.add_argument("--params", metavar="FILE", help=help)


def add_out(p, metavar: str = "DIR", help: str = "output folder", required: bool = True,
            default=None):
    p.add_argument("--out", required=required, default=default, metavar=metavar, help=help)


def add_quiet(p):
    p.add_argument("--quiet", action="store_true", help="no progress display")


def add_no_plots(p, what: str = "the figures"):
    p.add_argument("--no-plots", action="store_true", help=f"skip {what}")
    _alias(p, "--no-plots", "no_plots", store_const=True)


def add_horizon(p, default: float, help: str):
    p.add_argument("--horizon-s", type=float, default=default, metavar="S", help=help)
    _alias(p, "--horizon-s", "horizon_s", type=float)


def add_seed(p, help: str = "sensor-noise seed"):
    p.add_argument("--seed", type=int, default=0, help=help)


def add_duration(p, help: str = "simulate only the first SECONDS of each experiment"):
    p.add_argument("--duration", type=positive_float, default=None, metavar="SECONDS", help=help)


def add_seeds(p, default: int, help: str):
    p.add_argument("--seeds", type=int, default=default, metavar="N", help=help)


def add_payloads(p, default, help: str, flag: str = "--payloads-kg", with_allow: bool = True):
    """A comma-separated payload list (kg), and (once per parser) --allow-payload-outside."""
    p.add_argument(flag, default=",".join(f"{v:g}" for v in default), metavar="KG,...",
                   help=help + f" (rated {PAYLOAD_RANGE_KG[0]:g}..{PAYLOAD_RANGE_KG[1]:g} kg; "
                   "default %(default)s)")
    if with_allow:
        add_allow_payload(p)


def add_allow_payload(p):
    p.add_argument("--allow-payload-outside", action="store_true",
                   help=f"accept payloads outside the rated {PAYLOAD_RANGE_KG[0]:g}.."
                   f"{PAYLOAD_RANGE_KG[1]:g} kg (with a warning)")
    _alias(p, "--allow-payload-outside", "allow_payload_outside", store_const=True)


def parse_floats(text: str, flag: str) -> list:
    """'1,2.5,3' -> [1.0, 2.5, 3.0]; InputError naming the flag if not finite numbers, for an
    empty item or a value given twice."""
    items = input_limits.list_items(text, flag)
    try:
        vals = [float(v) for v in items]
    except ValueError:
        raise InputError(f"expected comma-separated numbers, got {text!r}", field=flag) from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"expected finite comma-separated numbers, got {text!r}", field=flag)
    return input_limits.check_distinct(vals, flag)


def parse_payloads(text: str, allow_outside: bool, flag: str = "--payloads-kg",
                   prog: str = "hydroarc") -> list:
    """Check a payload list against the rating
    (:func:`hydroarc_jax.input_limits.check_payloads`) and warn on stderr about payloads
    outside it when they are allowed."""
    vals = input_limits.check_payloads(parse_floats(text, flag), allow_outside, field=flag)
    outside = input_limits.payloads_outside_rating(vals)
    if outside:
        lo, hi = PAYLOAD_RANGE_KG
        print(f"{prog}: warning: payload(s) {outside} kg outside the arm's rated "
              f"{lo:g}..{hi:g} kg", file=sys.stderr)
    return vals


def parse_names(text: str, valid, flag: str) -> list:
    names = input_limits.list_items(text, flag)
    bad = [n for n in names if n not in valid]
    if bad:
        raise InputError(f"unknown name(s) {bad or [text]}; valid: {', '.join(valid)}",
                         field=flag)
    return names


def parse_experiments(text: str, flag: str) -> list:
    """Experiment names: bundled, ``FILE.json[:NAME]`` or ``FILE.csv`` (InputError: exit 2)."""
    from hydroarc_jax.experiments import EXPERIMENT_NAMES, is_experiment

    names = input_limits.list_items(text, flag)
    bad = [n for n in names if not is_experiment(n)]
    if bad:
        raise InputError(f"unknown experiment(s) {bad or [text]}; valid: "
                         f"{', '.join(EXPERIMENT_NAMES)}, FILE.json:NAME (an experiments "
                         "file) or FILE.csv (time s, position m)", field=flag)
    return names


def experiment_name(text: str) -> str:
    """argparse type: one experiment name (see :func:`parse_experiments`)."""
    try:
        return parse_experiments(text, "--experiment")[0] if "," not in text else _one(text)
    except InputError as e:
        raise argparse.ArgumentTypeError(str(e)) from None  # names the file and field


def _one(text):
    raise InputError(f"one experiment, not a list: {text!r}", field="--experiment")


def positive_float(text):
    """argparse type: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v
