"""End to end on the bundled synthetic logs (noise on, truth differs from the defaults):
`hydroarc identify` reaches the issue's accuracy, its 95 % intervals cover the truth, the
params.json loads and, fed back into the closed-loop simulation, reproduces the logged runs;
a diverging dynamic stage keeps the static estimates, flagged, with no NaN in the file."""

import json
import math

import numpy as np
import pytest

from hydroarc_jax import jsonfiles, plant_files
from hydroarc.cli import main
from hydroarc.synth_logs import synth_logs
from identification import IdentifyConfig, identify, load_logs

LOGS = jsonfiles.data_path("logs")
TOL = {"kq1": 0.01, "kq2": 0.01, "beta_e": 0.05, "Fc": 0.10, "b_v": 0.10}


def _strict_json(path):
    def bad(c):
        raise AssertionError(f"{path} holds {c}")
    return json.loads(path.read_text(), parse_constant=bad)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ident")
    # Held-out logs: the same test plan with another noise seed (same shapes as the bundled
    # set, so the closed-loop compilation is shared with the replay test below).
    val = synth_logs(tmp / "val", seed=11)
    held = [lg.path for lg in val if lg.name in ("ext_v040p00mmps", "ret_v150p00mmps")]
    out = tmp / "params.json"
    rc = main(["identify", str(LOGS), "--out", str(out), "--report", str(tmp / "report"),
               "--validate", *held, "--quiet"])
    return tmp, rc, out


def test_identify_reaches_the_accuracy_targets(run):
    tmp, rc, out = run
    assert rc == 0
    truth = plant_files.load_params(LOGS / "truth.json")
    got = plant_files.load_params(out)  # the file is a full, valid parameter set
    for name, tol in TOL.items():
        t, g = getattr(truth, name), getattr(got, name)
        assert abs(g - t) <= tol * abs(t), f"{name}: {g} vs truth {t}"
    # Not the defaults: the fit moved every identified field off the initial values.
    default = plant_files.load_params()
    assert abs(got.beta_e - default.beta_e) > 0.1 * default.beta_e
    # Fields that are not identified are copied from the initial parameters; the payload is
    # the logs' one.
    assert (got.A1, got.Vh2, got.Ps) == (default.A1, default.Vh2, default.Ps)
    assert got.payload_kg == truth.payload_kg
    # The valve bandwidth is fitted from the transients by default.
    assert got.valve_hz == pytest.approx(truth.valve_hz, rel=0.02)
    doc = _strict_json(out)
    assert doc["status"] == "ok" and doc["reasons"] == [], doc["reasons"]


def test_intervals_cover_the_truth_and_the_file_has_no_nan(run):
    tmp, rc, out = run
    doc = _strict_json(out)
    truth = plant_files.load_params(LOGS / "truth.json")
    se = doc["std_errors"]
    assert set(TOL) <= set(se) and all(v > 0 and math.isfinite(v) for v in se.values())
    iv = doc["fit"]["intervals_95"]
    for name in ("kq1", "kq2", "beta_e"):
        lo, hi = iv[name]
        assert lo < getattr(truth, name) < hi, name
        assert hi - lo == pytest.approx(2 * 1.959963984540054 * se[name], rel=1e-9)
    dyn = doc["fit"]["dynamic"]
    assert dyn["status"] == "ok" and dyn["converged"]
    # Residuals at the noise level: the model is the truth's structure.
    assert 0.9 < dyn["residual_variance"] < 1.1
    corr = doc["fit"]["correlation"]
    m = np.array(corr["matrix"])
    np.testing.assert_allclose(np.diag(m), 1.0)
    np.testing.assert_allclose(m, m.T, atol=1e-12)
    assert doc["provenance"]["logs"][0]["synthetic"] is True


def test_fit_metrics_report_and_validation(run):
    tmp, rc, out = run
    doc = _strict_json(out)
    nrmse = doc["fit"]["nrmse"]
    assert len(nrmse) == 12
    for name, m in nrmse.items():
        assert m["x"] < 0.1 and m["p1"] < 0.2 and m["p2"] < 0.2, name
    # RMS residual at the sensor noise (0.3 mm, 0.3 bar): nothing left to explain.
    for r in doc["fit"]["rms"].values():
        assert r["x_m"] < 0.35e-3 and r["p1_Pa"] < 0.35e5 and r["p2_Pa"] < 0.35e5
    val = doc["fit"]["validation"]["rms"]
    assert set(val) == {"ext_v040p00mmps", "ret_v150p00mmps"}
    for r in val.values():  # predicted from measured (noisy) starts: a bit above the noise
        assert r["x_m"] < 0.5e-3 and r["p1_Pa"] < 1.0e5 and r["p2_Pa"] < 1.0e5
    rep = tmp / "report"
    text = (rep / "report.md").read_text()
    for f in ("friction.png", "flow_map.png", "residuals.png", "fit_ext_v010p00mmps.png",
              "validation_ret_v150p00mmps.png"):
        assert (rep / f).stat().st_size > 5000, f
        assert f"({f})" in text
    assert "synthetic" in text and "| beta_e |" in text and "Held-out" in text
    # the free-run fit beside the multiple-shooting one, a row per log
    free = text.split("## Free-run fit per log")[1].split("##")[0]
    assert sum(line.startswith("| ext_") or line.startswith("| ret_") for line in free.splitlines()) == 12


def test_identified_params_reproduce_the_logged_closed_loop_runs(run, tmp_path):
    """The params.json fed back into the closed-loop simulation (same controller, same test
    plan, same noise seed) reproduces the logs far below the sensor noise; the defaults and a
    1 % flow-gain error do not."""
    _, _, out = run
    logged = {lg.name: lg for lg in load_logs([LOGS])}
    assert main(["synth-logs", "--out", str(tmp_path / "replay"), "--seed", "0",
                 "--params", str(out)]) == 0
    replay = load_logs([tmp_path / "replay"])
    worst = {c: max(np.sqrt(np.mean((getattr(r, c) - getattr(logged[r.name], c)) ** 2))
                    for r in replay) for c in ("x", "p1", "p2")}
    assert worst["x"] < 2e-5 and worst["p1"] < 1e4 and worst["p2"] < 1e4, worst
    # Reference for those thresholds: the truth with kq1 1 % off misses by more.
    truth = plant_files.load_params(LOGS / "truth.json")
    off = synth_logs(None, seed=0, truth=truth._replace(kq1=truth.kq1 * 1.01))
    worst_off = max(np.sqrt(np.mean((r.p1 - logged[r.name].p1) ** 2))
                    for r in off)
    assert worst_off > 2 * worst["p1"]


def test_diverging_dynamic_stage_keeps_the_static_estimates(run, tmp_path, capsys):
    """An absurd valve bandwidth (10 kHz: the spool's explicit RK4 is unstable at 0.25 ms) makes
    the plant simulation blow up: the stage says so, the static estimates are written, flagged,
    the verdict is failed (exit 1), the report is still written, and no file holds NaN."""
    out = tmp_path / "p.json"
    rc = main(["identify", str(LOGS), "--out", str(out), "--report", str(tmp_path / "rep"),
               "--init", str(_init_with(tmp_path, valve_hz=1e4)), "--quiet"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "dynamic stage failed" in err and "static estimates" in err and "verdict: failed" in err
    doc = _strict_json(out)
    assert doc["fit"]["dynamic"]["status"] == "failed" and doc["status"] == "failed"
    # The report is still written, and says why.
    assert "## Verdict: failed" in (tmp_path / "rep" / "report.md").read_text()
    assert "beta_e" not in doc["std_errors"] and "kq1" in doc["std_errors"]
    truth = plant_files.load_params(LOGS / "truth.json")
    assert doc["params"]["kq1"] == pytest.approx(truth.kq1, rel=0.02)  # static stage value


def _init_with(tmp_path, **changes):
    p = tmp_path / "init.json"
    plant_files.save_params(p, plant_files.load_params()._replace(**changes))
    return p


def test_fixed_parameter_is_not_estimated(run):
    res = identify([LOGS], IdentifyConfig(fix=["Fs=330", "vs=0.012"], dynamic=False))
    assert res.params.Fs == 330.0 and res.params.vs == 0.012
    assert "Fs" not in res.std_errors and "vs" not in res.std_errors
    assert res.fit["dynamic"]["status"] == "skipped"
