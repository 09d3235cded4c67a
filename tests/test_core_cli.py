"""The hydroarc CLI: end to end on short runs, and the bad-input contract."""

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hydroarc.cli import main
from hydroarc_jax.jsonfiles import data_path

SUMMARY_FIELDS = {
    "controller", "experiment", "payload_kg", "rms_error_m", "max_error_m", "final_error_m",
    "max_abs_u_V", "saturation_fraction", "p1_min_Pa", "p1_max_Pa", "p2_min_Pa", "p2_max_Pa",
    "diverged",
}


def test_simulate_end_to_end(tmp_path):
    out = tmp_path / "run"
    rc = main(["simulate", "--controller", "arc1", "--experiment", "fast-p2p",
               "--payload-kg", "15", "--duration", "0.6", "--out", str(out)])
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_FIELDS <= set(summary)
    assert summary["payload_kg"] == 15.0 and summary["diverged"] is False
    assert all(math.isfinite(v) for v in summary.values() if isinstance(v, float))
    rows = (out / "rollout.csv").read_text().splitlines()
    assert rows[0].startswith("t,x,v,p1,p2") and len(rows) == 601
    assert (out / "tracking.png").read_bytes()[:4] == b"\x89PNG"


def test_compare_end_to_end(tmp_path):
    out = tmp_path / "cmp"
    assert main(["compare", "--duration", "0.4", "--out", str(out)]) == 0
    records = json.loads((out / "comparison.json").read_text())
    assert len(records) == 16
    assert {r["controller"] for r in records} == {"arc1", "arc1v", "arc2", "pid"}
    md = (out / "comparison.md").read_text()
    assert "ARC1 <= ARC2 < PID" in md and "Paper:" in md
    assert len(list(out.glob("*.png"))) == 4


def test_unknown_controller_lists_valid_names(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--controller", "lqr", "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "arc1" in err and "arc2" in err and "pid" in err
    assert not (tmp_path / "x").exists()


def test_unknown_experiment_lists_valid_names(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--experiment", "square", "--out", str(tmp_path / "x")])
    assert e.value.code == 2
    assert "fast-p2p" in capsys.readouterr().err


def _params_doc():
    return json.loads(data_path("plant_params.json").read_text())


@pytest.mark.parametrize("field, value, expect", [
    ("beta_e", None, "missing"),
    ("kq1", -3.59e-8, "must be > 0"),
    ("A1", float("nan"), "not finite"),
    ("Fc", "200", "expected a number"),
])
def test_bad_params_file_names_field_and_file_and_writes_nothing(tmp_path, capsys, field, value, expect):
    doc = _params_doc()
    if value is None:
        del doc["params"][field]
    else:
        doc["params"][field] = value
    bad = tmp_path / "bad_params.json"
    bad.write_text(json.dumps(doc))  # json writes NaN as the literal NaN, which it reads back
    out = tmp_path / "out"
    rc = main(["simulate", "--params", str(bad), "--duration", "0.1", "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert str(bad) in err and f"'{field}'" in err and expect in err
    assert not out.exists()


def test_bad_gains_file_names_field(tmp_path, capsys):
    doc = json.loads(data_path("gains_arc_paper.json").read_text())
    doc["gains"]["k2s"] = -1.0
    bad = tmp_path / "g.json"
    bad.write_text(json.dumps(doc))
    rc = main(["compare", "--arc-gains", str(bad), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "g.json" in err and "'k2s'" in err
    assert not (tmp_path / "o").exists()


def test_diverged_run_is_reported_not_crashed(tmp_path, capsys):
    doc = _params_doc()
    doc["params"]["beta_e"] = 3e11  # too stiff for RK4 at 0.25 ms: the integration blows up
    bad = tmp_path / "stiff.json"
    bad.write_text(json.dumps(doc))
    out = tmp_path / "o"
    rc = main(["simulate", "--experiment", "fast-p2p", "--params", str(bad), "--duration", "1",
               "--out", str(out)])
    assert rc == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["diverged"] is True and s["diverged_step"] >= 0
    assert "diverged at step" in capsys.readouterr().err


def test_every_subcommand_has_help(capsys):
    from hydroarc.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert {"simulate", "compare"} <= set(sub.choices)
    for name in sub.choices:
        with pytest.raises(SystemExit) as e:
            main([name, "--help"])
        assert e.value.code == 0
        assert "usage: hydroarc " + name in capsys.readouterr().out


@pytest.mark.skipif(shutil.which("hydroarc", path=str(Path(sys.executable).parent)) is None,
                    reason="the package is not installed in this environment")
def test_installed_console_script_runs_from_anywhere(tmp_path):
    """The installed wheel (not the source tree) carries its default data."""
    exe = shutil.which("hydroarc", path=str(Path(sys.executable).parent))
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([exe, "simulate", "--duration", "0.2", "--out", str(tmp_path / "o")],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["diverged"] is False


def test_atomic_writes_get_ordinary_file_modes(tmp_path):
    from hydroarc_jax.jsonfiles import write_atomic

    mask = os.umask(0o022)
    try:
        write_atomic(tmp_path / "a.txt", "x")
    finally:
        os.umask(mask)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]  # no temporary left behind


def test_old_flag_spellings_still_work_with_a_warning(capsys):
    """One flag name per concept; the old spellings are accepted and say what to use."""
    from hydroarc.cli import build_parser
    from hydroarc.options import DEPRECATED_FLAGS

    parser = build_parser()
    args = parser.parse_args(["tune", "--out", "o", "--horizon", "0.7", "--allow-any-payload",
                              "--no-plot"])
    assert args.horizon_s == 0.7 and args.allow_payload_outside and args.no_plots
    err = capsys.readouterr().err
    for old, new in DEPRECATED_FLAGS.items():
        assert f"{old} is deprecated; use {new}" in err
    new = parser.parse_args(["tune", "--out", "o", "--horizon-s", "0.7"])
    assert new.horizon_s == 0.7 and not new.allow_payload_outside and not new.no_plots
    assert capsys.readouterr().err == ""


def test_one_payload_rating_everywhere(tmp_path):
    """simulate, tune, sweep and pipeline refuse 60 kg the same way (exit 2, nothing run)."""
    for argv in (["simulate", "--payload-kg", "60", "--out", str(tmp_path / "s")],
                 ["tune", "--payloads-kg", "60", "--out", str(tmp_path / "t")],
                 ["sweep", "--grid", "kp=5:10:2", "--payloads-kg", "60", "--out",
                  str(tmp_path / "w")],
                 ["pipeline", "--payloads-kg", "60", "--out", str(tmp_path / "p")]):
        assert main(argv) == 2, argv
    assert not any(tmp_path.iterdir())


# -- the error policy (issue 12): one line for the unexpected, a traceback only with --debug ----

def _boom(*a, **k):
    raise RuntimeError("boom\nsecond line of the message")


def test_unexpected_error_is_one_line_and_exit_1(tmp_path, capsys, monkeypatch):
    import hydroarc_jax.simulate

    # simulate_cmd imports the simulation when the command runs: stub it at its definition
    monkeypatch.setattr(hydroarc_jax.simulate, "simulate", _boom)
    out = tmp_path / "o"
    assert main(["simulate", "--duration", "0.02", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "unexpected RuntimeError: boom second line of the message" in err
    assert f"outputs in {out} may be incomplete" in err and "--debug" in err


def test_debug_flag_shows_the_traceback(tmp_path, capsys, monkeypatch):
    import hydroarc_jax.simulate

    monkeypatch.setattr(hydroarc_jax.simulate, "simulate", _boom)
    for argv in (["--debug", "simulate"], ["simulate", "--debug"]):
        assert main(argv + ["--duration", "0.02", "--out", str(tmp_path / "o")]) == 1
        err = capsys.readouterr().err
        assert "Traceback" in err and "RuntimeError: boom" in err
    monkeypatch.setenv("HYDROARC_DEBUG", "1")
    assert main(["simulate", "--duration", "0.02", "--out", str(tmp_path / "o")]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_input_errors_stay_exit_2_with_the_field(tmp_path, capsys):
    assert main(["simulate", "--seed", "-3", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "field '--seed'" in err and "Traceback" not in err and not (tmp_path / "o").exists()
