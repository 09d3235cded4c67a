"""Identification that knows when it is guessing: one log, dead and flat channels, too few
speeds for a friction term, held parameters without errors, duplicate logs and logs with the
same file name in two folders."""

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hydroarc_jax import jsonfiles, plant_files
from identification import IdentifyConfig, identify, load_logs
from identification import excitation
from identification.static_fit import fit_friction, friction_model

LOGS = jsonfiles.data_path("logs")
ROOT = Path(__file__).resolve().parent.parent


def _finite_json(text: str) -> bool:
    return not any(w in text for w in ("NaN", "Infinity"))


def test_one_log_gives_a_verdict_and_finite_numbers(tmp_path):
    """The first try of a new user: one run. Before, the log-cluster covariance had an
    infinite quantile with one log and every standard error came out inf (the JSON writer
    then refused the file)."""
    out = tmp_path / "p.json"
    r = subprocess.run([sys.executable, "-m", "hydroarc.cli", "identify",
                        str(LOGS / "ext_v010p00mmps.csv"), "--out", str(out), "--quiet",
                        "--max-iter", "12"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode in (0, 1), r.stderr
    text = out.read_text()
    assert _finite_json(text)
    doc = json.loads(text)
    assert doc["status"] in ("ok", "warning", "failed") and doc["reasons"]
    assert any("one log" in x for x in doc["reasons"])
    se = doc["std_errors"]
    # The flow gains and the bulk modulus are estimated, with finite errors ...
    for n in ("kq1", "kq2", "beta_e"):
        assert n in se and 0 < se[n] < float("inf")
    # ... and a held parameter has neither a standard error nor an interval.
    for n in doc["held"]:
        assert n not in se and n not in doc["intervals_95"]


def _one_speed(v=0.04):
    return v, [lg for lg in load_logs([LOGS]) if abs(lg.metadata.get("speed_mps", 0) - v) < 1e-9]


def test_friction_at_one_speed_holds_the_viscous_term():
    """Two friction points at +-v: Coulomb and viscous friction are one number there. Before,
    the singular least squares gave Fc with an error of 1e-9 N and b_v 'estimated'."""
    from hydroarc_jax.params import PlantParams

    p = PlantParams()
    v = np.array([0.04, -0.04])
    F = friction_model(v, 250.0, 300.0, 0.01, 900.0)
    fr = fit_friction(v, F, np.full(2, 5.0), p)
    assert "b_v" in fr.held and "b_v" not in fr.std_errors and fr.b_v == p.b_v
    # Fc takes what the held b_v leaves: the force at 0.04 m/s with the plant's b_v.
    assert fr.Fc == pytest.approx(250.0 + (900.0 - p.b_v) * 0.04 + (300 - 250) * np.exp(-16), rel=1e-6)
    # At two speeds both are estimated, with errors.
    v2 = np.array([0.04, -0.04, 0.15, -0.15])
    fr2 = fit_friction(v2, friction_model(v2, 250.0, 300.0, 0.01, 900.0) + [1, -1, 1, -1],
                       np.full(4, 5.0), p)
    assert not {"Fc", "b_v"} & set(fr2.held) and fr2.b_v == pytest.approx(900.0, rel=0.01)
    assert fr2.std_errors["b_v"] > 0


def test_speed_levels_merge_close_speeds():
    assert excitation.speed_levels([0.04, -0.04, 0.041]) == [0.04]
    assert len(excitation.speed_levels([0.04, -0.04, 0.15])) == 2


@pytest.fixture(scope="module")
def bundled():
    return load_logs([LOGS])


def _reasons(logs):
    return excitation.channel_reasons(logs, plant_files.load_params())


def test_live_logs_raise_no_channel_reason(bundled):
    assert _reasons(bundled) == []


@pytest.mark.parametrize("case", ["dead p2", "flat p2", "x never moves", "dead u"])
def test_dead_and_flat_channels_fail_the_verdict_by_name(bundled, case):
    lg = copy.copy(bundled[3])
    rng = np.random.default_rng(0)
    if case == "dead p2":
        lg.p2 = np.full_like(lg.p2, 2.8e6)
    elif case == "flat p2":
        lg.p2 = 2.8e6 + 3e4 * rng.standard_normal(lg.p2.size)  # a dead sensor's noise
    elif case == "x never moves":
        lg.x = 0.1 + 3e-4 * rng.standard_normal(lg.x.size)
    else:
        lg.u = np.full_like(lg.u, 0.5)
    out = _reasons([bundled[0], lg])
    assert out and all(lvl == "failed" for lvl, _ in out), out
    chan = case.split()[1] if case.startswith(("dead", "flat")) else "x"
    assert any(lg.name in m and f"channel {chan}" in m or f"command {chan}" in m for _, m in out)


def test_a_log_whose_command_never_moves_is_named(bundled):
    lg = copy.copy(bundled[2])
    lg.u = 0.05 * np.sign(np.sin(np.arange(lg.u.size) * 0.01))
    out = _reasons([bundled[0], lg])
    assert out == [("warning", out[0][1])] and lg.name in out[0][1]
    assert _reasons([lg])[0][0] == "failed"


def test_duplicates_are_dropped_and_ids_are_unique(tmp_path, bundled):
    a, b = tmp_path / "run_a", tmp_path / "run_b"
    shutil.copytree(LOGS, a)
    b.mkdir()
    for f in sorted(a.glob("*.csv"))[:2]:  # the same names, other content
        text = f.read_text().replace(",1", ",2", 1)
        (b / f.name).write_text(text)
    logs = load_logs([a, a / "ext_v010p00mmps.csv", b])
    kept, notes = excitation.drop_duplicates(logs)
    assert len(logs) == 15 and len(kept) == 14 and len(notes) == 1
    assert "ext_v010p00mmps.csv" in notes[0]
    excitation.assign_ids(kept)
    ids = [lg.name for lg in kept]
    assert len(set(ids)) == len(ids)
    assert "run_a/ext_v010p00mmps" in ids and "run_b/ext_v010p00mmps" in ids
    assert "ret_v250p00mmps" in ids  # unique stems stay as they are


def test_identify_drops_duplicates_and_keys_results_by_id(tmp_path):
    """End to end (static stage only): a duplicate is dropped with a note, a dead channel and
    a one-speed friction term are named, results are keyed by unique ids."""
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    for name in ("ext_v040p00mmps.csv", "ret_v040p00mmps.csv"):
        shutil.copy(LOGS / name, a / name)
    text = (LOGS / "ext_v040p00mmps.csv").read_text().replace(",1", ",2", 1)
    (b / "ext_v040p00mmps.csv").write_text(text)
    logs = load_logs([a, a / "ret_v040p00mmps.csv", b])
    for lg in logs[1:3]:  # ret, read twice: its p2 sensor dead
        lg.p2 = np.full_like(lg.p2, 3.0e6)
    res = identify(logs, IdentifyConfig(dynamic=False))
    assert len(res.logs) == 3
    assert res.status == "failed"
    assert any("same samples" in r for r in res.reasons)
    assert any("channel p2 is dead" in r and "ret_v040p00mmps" in r for r in res.reasons)
    assert any("b_v" in r and "one speed" in r for r in res.reasons)
    assert "b_v" in res.held and "b_v" not in res.std_errors and "b_v" not in res.intervals
    assert set(res.fit["nrmse"]) == {"a/ext_v040p00mmps", "b/ext_v040p00mmps", "ret_v040p00mmps"}
    res.save(tmp_path / "p.json")
    assert _finite_json((tmp_path / "p.json").read_text())
    assert "identification of 3 log(s): failed" in str(res)


def test_free_run_fit_tells_the_true_plant_from_a_wrong_one(bundled):
    """The report's free run (the logged command, no restarts): the truth of the bundled logs
    predicts the pressures far better than the truth with beta_e x0.5."""
    from types import SimpleNamespace

    from identification import segment_logs
    from identification.report import free_run

    truth = plant_files.load_params(LOGS / "truth.json")
    logs = [bundled[2], bundled[10]]

    def fr(p):
        res = SimpleNamespace(logs=logs, params=p, fit={"model": {}},
                              diagnostics={"segs": segment_logs(logs, p)})
        return free_run(res)

    good, bad = fr(truth), fr(truth._replace(beta_e=0.5 * truth.beta_e))
    assert set(good) == {lg.name for lg in logs}
    for name in good:
        for c in ("p1", "p2"):
            assert good[name][c] < 0.3 and bad[name][c] > 2 * good[name][c], (name, c, good, bad)
