"""Start-up speed of the CLI (issue 13): ``hydroarc --help`` and argument errors never import
JAX, only the chosen command's module is imported, float64 whichever import order, and the
persistent compilation cache is switched on by the CLI only (off by flag or environment)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _py(code: str, env_extra=None, timeout=240):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "HYDROARC_"))}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(env_extra or {})
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=timeout, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def test_help_and_argument_errors_do_not_import_jax():
    out = _py("""
import sys
from hydroarc.cli import main
for argv, code in ((['--help'], 0), (['--version'], 0), (['no-such-command'], 2), ([], 2)):
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    assert rc == code, (argv, rc)
assert 'jax' not in sys.modules, 'jax imported'
assert not [m for m in sys.modules if m.endswith('_cmd')], 'a command module imported'
import hydroarc_jax
assert hydroarc_jax.__version__ and 'jax' not in sys.modules
print('ok')
""")
    assert out.strip().endswith("ok")


def test_top_level_help_lists_every_command_with_its_modules_help():
    from hydroarc import cli

    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    full = {a.dest: a.help for a in sub._choices_actions}
    assert full == {n: h for n, _, h in cli.COMMANDS}
    lazy = next(a for a in cli.build_parser(lazy=True)._actions if a.dest == "command")
    assert [a.dest for a in lazy._choices_actions] == list(full)


def test_float64_whichever_import_order():
    code = """
{first}
import hydroarc_jax
from hydroarc_jax.params import PlantParams
import jax, jax.numpy as jnp
from hydroarc_jax.geometry import swing_arm_angle
assert jax.config.jax_enable_x64
assert jnp.asarray(1.0).dtype == jnp.float64 and jnp.zeros(2).dtype == jnp.float64
assert jnp.asarray(swing_arm_angle(jnp.asarray(0.1), PlantParams())).dtype == jnp.float64
print('ok')
"""
    for first in ("", "import jax", "import jax.numpy as jnp; jnp.zeros(1)"):
        assert _py(code.format(first=first)).strip() == "ok", first


def test_compile_cache_is_cli_only_and_can_be_turned_off(tmp_path):
    probe = """
import os, sys
from hydroarc import cli
import hydroarc_jax.params  # the library: no cache
import jax
assert not jax.config.jax_compilation_cache_dir, jax.config.jax_compilation_cache_dir
print(cli.enable_compile_cache())
print(jax.config.jax_compilation_cache_dir)
"""
    out = _py(probe, {"XDG_CACHE_HOME": str(tmp_path)}).split()
    want = str(tmp_path / "hydroarc_jax" / "jax")
    assert out == [want, want]
    off = _py(probe, {"XDG_CACHE_HOME": str(tmp_path), "HYDROARC_COMPILE_CACHE": "0"}).split()
    assert off == ["None", "None"]
    # before JAX is imported, through JAX's own environment variables (nothing imported)
    env_probe = """
import os, sys
from hydroarc import cli
cli.enable_compile_cache()
assert 'jax' not in sys.modules
import jax
print(jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
"""
    d, t = _py(env_probe, {"XDG_CACHE_HOME": str(tmp_path)}).split()
    assert d == want and float(t) == cli_min()


def cli_min():
    from hydroarc.cli import CACHE_MIN_COMPILE_TIME_S

    return CACHE_MIN_COMPILE_TIME_S


def test_no_compile_cache_flag_parses_before_and_after_the_command():
    from hydroarc.cli import build_parser

    p = build_parser("simulate", lazy=True)
    out = ["--out", "o"]
    assert p.parse_args(["--no-compile-cache", "simulate"] + out).no_compile_cache
    assert p.parse_args(["simulate", "--no-compile-cache"] + out).no_compile_cache
    assert not p.parse_args(["simulate"] + out).no_compile_cache


def _jax_after(argv: list, tmp_path) -> tuple[int, bool]:
    """(exit code, whether JAX got imported) of ``main(argv)`` in a fresh interpreter."""
    out = _py(f"""
import sys
from hydroarc.cli import main
try:
    rc = main({argv!r})
except SystemExit as e:
    rc = e.code
print('RESULT', rc, 'jax' in sys.modules)
""")
    line = [ln for ln in out.splitlines() if ln.startswith("RESULT")][-1].split()
    return int(line[1]), line[2] == "True"


def test_export_to_json_toml_header_csv_without_jax(tmp_path):
    """Issue 13: ``hydroarc export`` to the text formats never imports JAX (the gains, the
    plant, the scaled model and the reference filter's closed-form discretisation are read
    and computed with numpy; the C controller, generated from the traced step, does)."""
    gains = ROOT / "data" / "gains_arc_paper.json"
    for fmt, suffix in (("json", "json"), ("toml", "toml"), ("c-header", "h"), ("csv", "csv")):
        out = tmp_path / f"g.{suffix}"
        rc, jax_imported = _jax_after(["export", str(gains), "--format", fmt, "--force",
                                       "--out", str(out)], tmp_path)
        assert rc == 0 and out.stat().st_size > 0, (fmt, rc)
        assert not jax_imported, f"hydroarc export --format {fmt} imported JAX"


#: Every subcommand, with the arguments that make it get past argparse.
SUBCOMMANDS = ("simulate", "compare", "identify", "synth-logs", "tune", "sweep", "export",
               "pipeline")


def test_subcommand_help_and_argument_errors_without_jax(tmp_path):
    """Issue 13: ``hydroarc CMD --help`` (exit 0) and an argument error inside a subcommand
    (exit 2) answer before JAX or matplotlib is imported, for every subcommand: the parsers
    read only settings modules (tuning.config/limits/objective/sweep_spec, app.run_plan, the
    registry, io, params), and each command imports its computation when it runs."""
    for cmd in SUBCOMMANDS:
        for argv, code in (([cmd, "--help"], 0), ([cmd, "--no-such-flag"], 2)):
            out = _py(f"""
import sys
from hydroarc.cli import main
try:
    rc = main({argv!r})
except SystemExit as e:
    rc = e.code
print('RESULT', rc, 'jax' in sys.modules, 'matplotlib' in sys.modules)
""")
            line = [ln for ln in out.splitlines() if ln.startswith("RESULT")][-1].split()
            assert int(line[1]) == code, (argv, line)
            assert line[2:] == ["False", "False"], (argv, "jax / matplotlib imported", line)
    rc, jax_imported = _jax_after(["export"], tmp_path)  # a missing argument
    assert rc == 2 and not jax_imported


#: Modules the JAX-free paths stand on (export, the parsers, settings): each must import
#: without JAX, so that a regression names the module that brought JAX back.
JAX_FREE_MODULES = ("hydroarc_jax.params", "hydroarc_jax.errors", "hydroarc_jax.jsonfiles",
                    "hydroarc_jax.plant_files", "hydroarc_jax.gains_files",
                    "hydroarc_jax.params_verdict", "hydroarc_jax.input_limits",
                    "hydroarc_jax.export",
                    "hydroarc_jax.reference", "hydroarc_jax.experiments",
                    "hydroarc_jax.controllers", "hydroarc_jax.controllers.registry",
                    "hydroarc_jax.controllers.scaling", "hydroarc_jax.compare",
                    "hydroarc.options", "hydroarc.outputs",
                    "hydroarc.run_plan", "identification", "identification.logs",
                    "tuning", "tuning.config", "tuning.limits", "tuning.objective",
                    "tuning.sweep_spec", "tuning.gain_space")


def test_settings_modules_import_without_jax():
    out = _py(f"""
import importlib, sys
bad = []
for name in {JAX_FREE_MODULES!r}:
    importlib.import_module(name)
    if 'jax' in sys.modules:
        bad.append(name)
        break
print('BAD', bad)
""")
    assert out.strip().splitlines()[-1] == "BAD []", out
