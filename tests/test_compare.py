"""hydroarc compare with the valve-aware ARC1-V (issue 14): the records are the simulations
of the bundled arc1v gains, the report's summary table and ratio lines carry the records'
numbers, --controllers chooses and orders the set, bad names are exit 2 with nothing written."""

import json
import re

import numpy as np
import pytest

from hydroarc_jax import gains_files, jsonfiles
from hydroarc.cli import main
from hydroarc_jax.compare import (CONTROLLERS, PAPER_CASES, check_controllers,
                                  comparison_markdown, run_comparison, summary_table)
from hydroarc_jax.simulate import simulate

DUR = 0.3  # s: the start of each experiment, enough to differ between the controllers


@pytest.fixture(scope="module")
def arc_pair():
    return run_comparison(seed=0, duration=DUR, controllers=("arc1", "arc1v"))


def test_default_set_includes_arc1v():
    assert CONTROLLERS == ("arc1", "arc1v", "arc2", "pid")
    assert check_controllers(["pid", "arc1v", "pid"]) == ("pid", "arc1v")
    with pytest.raises(ValueError, match="unknown controller 'lqr'.*arc1v"):
        check_controllers(["arc1", "lqr"])
    with pytest.raises(ValueError):
        check_controllers([])


def test_arc1v_records_are_the_bundled_gains_simulated(arc_pair):
    records, series = arc_pair
    assert [(r["experiment"], r["payload_kg"], r["controller"]) for r in records] == [
        (e, p, c) for e, p in PAPER_CASES for c in ("arc1", "arc1v")]
    gains = gains_files.load_gains(None, "arc1v")[1]  # data/gains_arc1v.json
    assert gains.k4 > 0
    for (exp, payload) in PAPER_CASES:
        rec = next(r for r in records if (r["experiment"], r["payload_kg"], r["controller"])
                   == (exp, payload, "arc1v"))
        ref = simulate("arc1v", exp, payload, gains=gains, seed=0, duration=DUR)
        assert rec["max_error_m"] == ref.summary["max_error_m"]
        assert rec["rms_error_m"] == ref.summary["rms_error_m"]
        s = series[(exp, payload)]["arc1v"]
        np.testing.assert_array_equal(s["u_V"], ref.series["u_V"])
        # the record's max error is the series' own max |x - x1d|
        assert rec["max_error_m"] == pytest.approx(float(np.max(np.abs(s["x"] - s["x1d"]))),
                                                   rel=1e-12)
        # and it is not ARC1's command
        assert np.max(np.abs(s["u_V"] - series[(exp, payload)]["arc1"]["u_V"])) > 1e-3


def test_report_carries_the_records_numbers(arc_pair):
    records, _ = arc_pair
    md = comparison_markdown(records, "note")
    assert md.startswith("# ARC1 and ARC1-V on the paper's experiments")
    table = summary_table(records)
    row = next(line for line in table if line.startswith("| ARC1-V |"))
    for (exp, payload) in PAPER_CASES:
        r = next(r for r in records if (r["experiment"], r["payload_kg"], r["controller"])
                 == (exp, payload, "arc1v"))
        assert f"{r['max_error_m'] * 1e3:.2f} / {r['rms_error_m'] * 1e3:.2f}" in row
    # one ratio line per case, its numbers from the records
    lines = [line for line in md.splitlines() if line.startswith("- ARC1-V against ARC1")]
    assert len(lines) == len(PAPER_CASES)
    r_v = next(r for r in records if r["experiment"] == "fast-p2p" and r["controller"] == "arc1v")
    r_1 = next(r for r in records if r["experiment"] == "fast-p2p" and r["controller"] == "arc1")
    fast = md.split("## fast-p2p")[1]
    m = re.search(r"ARC1-V against ARC1: max error ([\d.]+) / ([\d.]+) mm \(([\d.]+)x\)", fast)
    assert m is not None
    assert float(m.group(1)) == pytest.approx(r_v["max_error_m"] * 1e3, abs=6e-4)
    assert float(m.group(2)) == pytest.approx(r_1["max_error_m"] * 1e3, abs=6e-4)
    assert float(m.group(3)) == pytest.approx(r_v["max_error_m"] / r_1["max_error_m"], abs=6e-3)
    # the paper's ordering needs ARC2 and PID: not claimed without them
    assert "ARC1 <= ARC2 < PID" not in md


def test_cli_controllers_option(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert main(["compare", "--controllers", "arc1v,pid", "--duration", str(DUR),
                 "--out", str(out)]) == 0
    records = json.loads((out / "comparison.json").read_text())
    assert [r["controller"] for r in records] == ["arc1v", "pid"] * len(PAPER_CASES)
    ref = simulate("arc1v", "fast-p2p", 0.0, seed=0, duration=DUR).summary
    rec = next(r for r in records if r["controller"] == "arc1v" and r["experiment"] == "fast-p2p")
    assert rec["max_error_m"] == ref["max_error_m"]
    md = (out / "comparison.md").read_text()
    assert "| ARC1-V |" in md and "| PID+FF |" in md and "data/gains_arc1v.json" in md
    assert len(list(out.glob("*.png"))) == len(PAPER_CASES)
    assert "ARC1-V" in capsys.readouterr().out


def test_cli_bad_controller_and_gains_are_exit_2(tmp_path, capsys):
    out = tmp_path / "x"
    assert main(["compare", "--controllers", "arc1,lqr", "--out", str(out)]) == 2
    assert "--controllers" in capsys.readouterr().err and not out.exists()
    # ARC1 gains (no k4) given as ARC1-V gains
    paper = str(jsonfiles.data_path("gains_arc_paper.json"))
    assert main(["compare", "--arc1v-gains", paper, "--out", str(out)]) == 2
    assert "arc1v" in capsys.readouterr().err and not out.exists()
