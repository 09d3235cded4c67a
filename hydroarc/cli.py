"""The ``hydroarc`` command: a thin layer over the library.

Each subcommand module of this package adds its parsers through ``register(subparsers)``;
only the chosen command's module is imported (see :data:`COMMANDS`), and the persistent
compilation cache is switched on here (:func:`enable_compile_cache`; off with
``--no-compile-cache`` or ``HYDROARC_COMPILE_CACHE=0``);
a command parses arguments, checks every input (files, flags, output paths: see
:mod:`.outputs`), then calls documented library functions.

One error policy, here at the boundary:

- :class:`hydroarc_jax.errors.InputError` (bad input, found before any computation): one
  message naming the file, line and field, exit code 2, nothing written;
- a run that fails (a divergence, a failed validation): the command writes its outputs, says
  where, and returns 1;
- anything unexpected: one line (the exception's type and first line, and where the outputs
  are), exit code 1; the full traceback only with ``--debug`` (or ``HYDROARC_DEBUG=1``);
- Ctrl-C (exit code 130) and SIGTERM (143) alike: one line, the outputs kept as they are (a
  tuning's checkpoint: ``--resume`` continues it), the manifest marks the run interrupted,
  the folder lock is released.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from hydroarc_jax import __version__, input_limits

#: Subcommands, in the order of the pipeline: (name, module of this package that registers
#: it, one-line help). Only the chosen command's module is imported (``hydroarc --help`` and
#: an unknown command never import JAX); the help lines here must match the modules' own
#: (``tests/test_speed_cli.py`` checks).
COMMANDS = (
    ("simulate", "simulate_cmd",
     "simulate one experiment in closed loop and write summary, CSV and figure"),
    ("compare", "simulate_cmd", "the paper's comparison: ARC1, ARC2, PID on its four experiments"),
    ("synth-logs", "identify_cmd", "write synthetic constant-velocity test logs"),
    ("identify", "identify_cmd", "identify flow gains, bulk modulus and friction from logs"),
    ("replay", "replay_cmd",
     "re-simulate logged closed-loop runs with the identified plant and gains (free-run fit)"),
    ("tune", "tune_cmd",
     "tune controller gains over a scenario batch (CMA-ES, Adam or both; constraints; Pareto front)"),
    ("sweep", "sweep_cmd", "evaluate a grid of gains over payloads and experiments (heatmaps)"),
    ("export", "export_cmd", "export gains for a real-time target (json, toml, C, csv)"),
    ("verify", "verify_cmd", "check a C export against the JAX closed loop (compile, run, compare)"),
    ("pipeline", "pipeline_cmd", "the whole job: identify from logs, tune, validate, export, report"),
    ("params", "params_cmd",
     "write a documented plant-file template, or check a plant file for implausible numbers"),
)

#: Subcommand module names, in the order of the pipeline.
SUBCOMMAND_MODULES = tuple(dict.fromkeys(m for _, m, _ in COMMANDS))

NO_CACHE_HELP = ("do not use the persistent compilation cache (also HYDROARC_COMPILE_CACHE=0; "
                 "the cache folder is HYDROARC_COMPILE_CACHE_DIR, else "
                 "$XDG_CACHE_HOME/hydroarc_jax/jax, else ~/.cache/hydroarc_jax/jax)")

#: Compilations shorter than this are not written to the cache (JAX's default is 1 s, which
#: leaves out most of a short simulate's rollouts).
CACHE_MIN_COMPILE_TIME_S = 0.1

EPILOG = """\
pipeline: CSV logs -> identify -> params.json -> tune -> gains.json -> export
Parameter and gains files are JSON with SI values and named fields; the bundled defaults are
the paper's plant and gains. Exit codes: 0 ok, 1 a run failed (for example diverged; the
outputs are written and say where) or an unexpected error (one line; --debug shows the
traceback), 2 bad input (the message names the file, line and field; nothing is written)."""

DEBUG_HELP = "on an unexpected error, print the full traceback (also HYDROARC_DEBUG=1)"


def _module(name: str):
    return importlib.import_module(f".{name}", __package__)


def _chosen_command(argv) -> str | None:
    """The subcommand named in ``argv`` (the first word that is not an option; the top-level
    options take no value), or None."""
    for a in argv:
        if a == "--":
            return None
        if not a.startswith("-"):
            return a
    return None


def build_parser(command: str | None = None, *, lazy: bool = False) -> argparse.ArgumentParser:
    """The ``hydroarc`` parser. By default every subcommand's module is imported and
    registered. With ``lazy=True`` only ``command``'s module is; the other commands are
    placeholders (name and help, for ``hydroarc --help``)."""
    parser = argparse.ArgumentParser(
        prog="hydroarc",
        description="Simulate, identify, tune and export adaptive robust control of a "
        "single-rod electro-hydraulic swing arm (Bu & Yao ARC), in JAX.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"hydroarc_jax {__version__}")
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    parser.add_argument("--no-compile-cache", action="store_true", help=NO_CACHE_HELP)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = {m for n, m, _ in COMMANDS if not lazy or n == command}
    registered = set()
    for name, module, help_ in COMMANDS:
        if module in wanted and module not in registered:
            _module(module).register(sub)
            registered.add(module)
        if name not in sub.choices:
            sub.add_parser(name, help=help_, add_help=False)  # a placeholder: lazy, not chosen
    for p in sub.choices.values():  # also after the subcommand; SUPPRESS keeps a leading one
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
        p.add_argument("--no-compile-cache", action="store_true", default=argparse.SUPPRESS,
                       help=NO_CACHE_HELP)
    return parser


def compile_cache_dir() -> str:
    """Where the CLI keeps JAX's persistent compilation cache."""
    explicit = os.environ.get("HYDROARC_COMPILE_CACHE_DIR")
    if explicit:
        return explicit
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "hydroarc_jax", "jax")


def enable_compile_cache() -> str | None:
    """Switch JAX's persistent compilation cache on (the CLI only; importing the library
    never does). Through JAX's environment variables when JAX is not imported yet (so this
    imports nothing), through ``jax.config`` when it is (JAX decides once per process, at
    its first compilation, whether it uses the cache: in a process that has compiled before,
    a test calling :func:`main` for instance, the setting has no effect). Returns the folder,
    or None where ``HYDROARC_COMPILE_CACHE=0`` or the folder cannot be created."""
    if os.environ.get("HYDROARC_COMPILE_CACHE", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    path = compile_cache_dir()
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return None  # an unwritable home: run without the cache
    settings = {"jax_compilation_cache_dir": path,
                "jax_persistent_cache_min_compile_time_secs": CACHE_MIN_COMPILE_TIME_S}
    if "jax" in sys.modules:
        import jax

        for k, v in settings.items():
            jax.config.update(k, v)
    else:
        for k, v in settings.items():
            os.environ.setdefault(k.upper(), str(v))
    return path


def _one_line(e: BaseException, limit: int = 300) -> str:
    text = " ".join(str(e).split()) or type(e).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


#: Flags every command checks against :mod:`hydroarc_jax.input_limits` before its own work, by
#: argparse destination: durations in s, single seeds, seed counts, chunk sizes.
_DURATION_FLAGS = {"duration": "--duration", "horizon_s": "--horizon-s",
                   "heldout_duration": "--heldout-duration"}
_SEED_FLAGS = {"seed": "--seed"}
_COUNT_FLAGS = {"seeds": ("--seeds", input_limits.MAX_SEEDS, "noise seeds per scenario"),
                "heldout_seeds": ("--heldout-seeds", input_limits.MAX_SEEDS, "noise seeds"),
                "chunk_size": ("--chunk-size", input_limits.MAX_CHUNK_SIZE, "memory grows with it")}


def check_limits(args) -> None:
    """The documented limits of the flags a command has (InputError: exit 2, before any
    work). Commands check their other inputs themselves."""
    from hydroarc_jax import input_limits

    for dest, flag in _DURATION_FLAGS.items():
        if getattr(args, dest, None) is not None:
            setattr(args, dest, input_limits.check_duration(getattr(args, dest), flag))
    for dest, flag in _SEED_FLAGS.items():
        if getattr(args, dest, None) is not None:
            input_limits.check_seed(getattr(args, dest), flag)
    for dest, (flag, hi, why) in _COUNT_FLAGS.items():
        if getattr(args, dest, None) is not None:
            input_limits.check_count(getattr(args, dest), flag, hi, reason=why)


class Terminated(KeyboardInterrupt):
    """SIGTERM (a service manager stopping the run, ``kill PID``), handled as Ctrl-C is."""


def _raise_terminated(signum, frame):
    raise Terminated()


def _handle_sigterm():
    """Turn SIGTERM into :class:`Terminated` while a command runs; returns the previous
    handler (None where signals cannot be set: not the main thread)."""
    import signal

    try:
        return signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:
        return None


def check_contradictions(argv) -> None:
    """``--X`` and ``--no-X`` on one command line contradict each other (argparse would take
    the last one, silently): InputError naming both."""
    from hydroarc_jax.errors import InputError

    flags = []
    for a in argv:
        if a == "--":
            break
        if a.startswith("--"):
            flags.append(a.split("=", 1)[0])
    for f in flags:
        if f.startswith("--no-") and "--" + f[5:] in flags:
            raise InputError(f"contradicts --{f[5:]} on the same command line: give one of "
                             f"them", field=f)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_chosen_command(argv), lazy=True)
    args = parser.parse_args(argv)  # usage errors: argparse's message and exit code 2
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if not getattr(args, "no_compile_cache", False):
        enable_compile_cache()
    from hydroarc_jax.errors import InputError

    from . import outputs

    outputs.RUN_ARGV[:] = [str(a) for a in argv]
    debug = bool(getattr(args, "debug", False)) or os.environ.get("HYDROARC_DEBUG", "") not in ("", "0")
    name = f"hydroarc {args.command}"
    rc, crashed = 1, False
    previous = _handle_sigterm()
    try:
        check_contradictions(argv)
        check_limits(args)
        rc = int(args.func(args) or 0)
    except InputError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        rc = 2
    except KeyboardInterrupt as e:
        # the outputs stay as they are (the checkpoint of a tuning: --resume continues it),
        # the manifest records the run as interrupted, the lock is released (finish)
        terminated = isinstance(e, Terminated)
        where = outputs.active_folders()
        again = (f"; outputs in {', '.join(map(str, where))} are incomplete (tune: --resume "
                 f"continues from the last checkpoint)") if where else ""
        print(f"{name}: {'terminated (SIGTERM)' if terminated else 'interrupted'}{again}",
              file=sys.stderr)
        rc, crashed = (143 if terminated else 130), True
    except BrokenPipeError:  # stdout closed early (| head): nothing to report on it
        rc, crashed = 1, True
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
    except Exception as e:  # noqa: BLE001 -- the one place that turns a crash into a line
        rc, crashed = 1, True
        if debug:
            traceback.print_exc()
        where = outputs.active_folders()
        out = f"; outputs in {', '.join(map(str, where))} may be incomplete" if where else ""
        hint = "" if debug else " (run with --debug for the traceback)"
        print(f"{name}: error: unexpected {type(e).__name__}: {_one_line(e)}{out}{hint}",
              file=sys.stderr)
    finally:
        for path in outputs.finish(rc, crashed):
            print(f"{name}: removed stale {path} (not written by this run)", file=sys.stderr)
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)
    return rc


if __name__ == "__main__":
    sys.exit(main())
