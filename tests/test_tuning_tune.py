"""The gradient loop (NaN handling, Adam's state in the checkpoint), the keyword interface,
the gate refusing unchanged gains, and the ``hydroarc tune`` command end to end on a tiny
budget (CMA-ES, --pareto with --pick, re-pick, bad input).

The runs share tests/test_tuning_methods.py's tiny problem (fast-p2p, 0.3 s, 0 kg, one seed,
the nominal plant) and a tiny acceptance spec, so the compiled programs are shared."""

import csv
import json
import math

import numpy as np
import pytest

from hydroarc_jax import gains_files, jsonfiles
from hydroarc.cli import main
from hydroarc_jax.params import ArcGains
from tuning.acceptance import AcceptanceSpec
from tuning.tune import CHECKPOINT_FILE, TuningError, optimise, tune
from tuning.validate import validate

from conftest import write_tiny_acceptance

TINY = dict(controller="arc1", experiments=["fast-p2p"], payloads_kg=[0.0], seeds=[1],
            perturbation={}, horizon_s=0.3, progress=False, validate=False)
TINY_CLI = ["tune", "--experiments", "fast-p2p", "--payloads-kg", "0", "--seeds", "1",
            "--perturb", "none", "--horizon-s", "0.3", "--popsize", "4", "--quiet"]


@pytest.fixture
def spec_file(tmp_path):
    return write_tiny_acceptance(tmp_path)


# -- the optimiser loop on a synthetic objective ------------------------------------------

def _cliff(theta):
    """A bowl with its minimum at 3, behind a cliff at theta[0] = 1 where the value and the
    gradient are NaN (as a diverged rollout's gradient can be)."""
    theta = np.asarray(theta)
    if theta[0] >= 1.0:
        return (float("nan"), np.array([False])), np.full_like(theta, np.nan)
    return (float(np.sum((theta - 3.0) ** 2)), np.array([False])), 2.0 * (theta - 3.0)


def test_nan_gradient_is_skipped_and_never_reaches_adam(tmp_path):
    ck = tmp_path / CHECKPOINT_FILE
    res = optimise(_cliff, np.zeros(2), lambda t: np.clip(t, -10, 10), iterations=30,
                   learning_rate=0.4, ckpt_path=ck, checkpoint_every=1)
    assert res.skipped > 0
    assert math.isfinite(res.best_loss) and np.all(np.isfinite(res.best_theta))
    assert res.best_theta[0] < 1.0
    doc = json.loads(ck.read_text())
    leaves = [np.asarray(v, dtype=float) for v in doc["adam"]["opt_state"]]
    assert all(np.all(np.isfinite(v)) for v in leaves)  # Adam's moments stay finite
    # Adam counted only the finite gradients: its step counter equals the good iterations
    counts = [v for v in leaves if v.ndim == 0]
    assert counts and int(counts[0]) == 30 - res.skipped
    # Every skip halves the step and the loop keeps making progress on the finite side
    assert res.best_loss < _cliff(np.zeros(2))[0][0]
    rows = res.history
    for prev, row in zip(rows, rows[1:]):
        if row["skipped"] > prev["skipped"]:
            assert row["step_scale"] < prev["step_scale"]
            assert math.isnan(row["loss"])
            assert row["nan_fraction"] == 1.0


def test_nan_at_the_start_is_an_error():
    with pytest.raises(TuningError, match="initial gains"):
        optimise(_cliff, np.array([2.0, 0.0]), lambda t: t, iterations=3)


def test_keyword_interface_maps_onto_the_configs(tmp_path):
    """tune(...) with the keywords of earlier releases: the same run as the configs."""
    r = tune(**TINY, iterations=2, method="adam", out_dir=tmp_path, checkpoint_every=1)
    assert r.method == "adam" and len(r.history) == 2
    s = r.settings["scenarios"]
    assert s["experiments"] == ["fast-p2p"] and s["perturbations"] == [{}]
    assert s["horizon_s"] == 0.3 and s["seeds"] == [1]
    assert (tmp_path / CHECKPOINT_FILE).is_file()


# -- the gate ------------------------------------------------------------------------------

def test_unchanged_gains_never_validate(spec_file):
    paper = ArcGains()
    same = validate("arc1", paper, paper, experiments=["fast-p2p"], acceptance=spec_file)
    assert not same.validated
    obj = [c for c in same.acceptance["criteria"] if c["kind"] == "objective"][0]
    assert not obj["passed"] and same.loss_tuned == same.loss_initial


def test_horizons_option_parses_into_the_scenarios():
    from hydroarc.tune_cmd import parse_horizons

    assert parse_horizons("sine=full, slow-p2p=4") == {"sine": None, "slow-p2p": 4.0}
    assert parse_horizons("") == {}


def test_the_gate_judges_against_the_reference_gains(spec_file):
    # the search starts from a set with the standstill schedule on; the gate compares with
    # the gains the machine runs (the paper's), not with the start
    from tuning.config import OptimiserConfig, ScenarioConfig, ValidationConfig
    from tuning.tune import run_tuning

    start = ArcGains(gamma_hold=0.05)
    ref = jsonfiles.data_path("gains_arc_paper.json")
    scen = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(0.0,), seeds=(1,),
                          perturbations=({},), horizon_s=0.3)
    opt = OptimiserConfig(method="cma", iterations=1, popsize=4)
    runs = {}
    for key, r in (("ref", ref), ("init", None)):
        runs[key] = run_tuning("arc1", None, start, scen, opt,
                               validation=ValidationConfig(acceptance=spec_file,
                                                           reference_gains=r),
                               progress=False)
    assert runs["ref"].provenance["reference_gains"] == str(ref)
    assert runs["init"].provenance["reference_gains"] == "the initial gains"
    by_hand = validate("arc1", runs["ref"].gains, gains_files.load_gains(ref, "arc1")[1],
                       experiments=["fast-p2p"], acceptance=spec_file)
    assert runs["ref"].validation.loss_initial == by_hand.loss_initial
    assert runs["init"].validation.loss_initial != runs["ref"].validation.loss_initial
    # the result carries the gains the gate judged against (the pipeline's comparison uses
    # them instead of loading the file again)
    np.testing.assert_array_equal(np.asarray(runs["ref"].reference_gains.gamma),
                                  gains_files.load_gains(ref, "arc1")[1].gamma)
    assert float(runs["ref"].reference_gains.gamma_hold) == 1.0
    assert float(runs["init"].reference_gains.gamma_hold) == 0.05  # the start


# -- the command ---------------------------------------------------------------------------

def test_cli_end_to_end(tmp_path, capsys, spec_file):
    out = tmp_path / "run"
    rc = main(TINY_CLI + ["--iterations", "3", "--checkpoint-every", "2", "--accept",
                          str(spec_file), "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "acceptance" in text and "criteria pass" in text
    for name in ("gains.json", "history.csv", "validation.json", "tuning.png", CHECKPOINT_FILE):
        assert (out / name).is_file(), name
    name, gains, doc = gains_files.load_gains(out / "gains.json", "arc1")
    assert name == "arc1" and isinstance(doc["validated"], bool)
    prov = doc["provenance"]
    for key in ("params_file", "params_sha256", "scenarios", "objective", "seeds", "iterations",
                "initial_loss", "final_loss", "version", "date", "method", "constraints",
                "optimiser"):
        assert key in prov, key
    assert prov["method"] == "cma" and prov["iterations"] == 3
    assert prov["params_sha256"] == __import__("hashlib").sha256(
        jsonfiles.data_path("plant_params.json").read_bytes()).hexdigest()
    val = json.loads((out / "validation.json").read_text())
    assert val["validated"] == doc["validated"] and "fast-p2p" in val["tuned"]
    assert val["acceptance"]["passed"] == doc["validated"]
    assert {c["kind"] for c in val["acceptance"]["criteria"]} >= {"objective", "chatter"}
    rows = list(csv.DictReader((out / "history.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert {"best_loss", "best_violation", "feasible_share", "sigma", "kp"} <= set(rows[0])
    # the tuned gains are the best evaluated point, written exactly
    assert float(gains.kp) == pytest.approx(float(rows[-1]["kp"]), rel=1e-12)
    # an existing checkpoint without --resume is refused; with --resume more generations run
    assert main(TINY_CLI + ["--iterations", "3", "--accept", str(spec_file), "--out",
                            str(out)]) == 2
    assert main(TINY_CLI + ["--iterations", "4", "--accept", str(spec_file), "--out", str(out),
                            "--resume", "--no-plots"]) == 0
    assert json.loads((out / "gains.json").read_text())["provenance"]["iterations"] == 4
    # resuming a finished run keeps its checkpoint (a later --resume still finds it)
    assert main(TINY_CLI + ["--iterations", "4", "--accept", str(spec_file), "--out",
                            str(out), "--resume", "--no-plots"]) == 0
    assert (out / CHECKPOINT_FILE).is_file()


def test_cli_pareto_pick_and_repick(tmp_path, capsys, spec_file):
    out = tmp_path / "front"
    rc = main(TINY_CLI[:-3] + ["--popsize", "2", "--quiet", "--iterations", "2",
                               "--pareto", "chatter=0.8,1.2", "--pick", "min-error",
                               "--accept", str(spec_file), "--out", str(out)])
    err = capsys.readouterr()
    doc = json.loads((out / "pareto.json").read_text())
    if not any(p["validated"] for p in doc["points"]):  # the front is written, no pick
        assert rc == 1 and "no point of the front passed" in err.err
        assert not (out / "gains.json").exists()
    else:
        assert rc == 0 and (out / "gains.json").is_file()
    for name in ("pareto.json", "pareto.csv", "pareto.md", "pareto.png",
                 "points/0/gains.json", "points/1/validation.json"):
        assert (out / name).is_file(), name
    assert "Pareto front of 2 CMA-ES searches" in err.out
    # what is recorded is what ran: CMA-ES searches, whatever the default method
    assert doc["provenance"]["optimiser"]["method"] == "cma"
    ck = json.loads((out / "checkpoint.json").read_text())
    assert ck["settings"]["optimiser"]["method"] == "cma"
    # re-pick on the finished front with only point 1 validated
    for p in doc["points"]:
        p["validated"] = p["on_front"] = p["index"] == 1
    (out / "pareto.json").write_text(json.dumps(doc))
    assert main(["tune", "--pick", "min-error", "--out", str(out)]) == 0
    assert (out / "gains.json").read_text() == (out / "points/1/gains.json").read_text()
    assert main(["tune", "--pick", "bogus", "--out", str(out)]) == 2


@pytest.mark.parametrize("extra, needle", [
    (["--tune", "kp,bogus"], "valid"),
    (["--bounds", "kp=40:10"], "reversed"),
    (["--bounds", "k2s=1:10", "--tune", "kp"], "not tuned"),
    (["--payloads-kg", "0,60"], "allow-payload-outside"),
    (["--payloads-kg", "-5"], ">= 0"),
    (["--experiments", "fast-p2p,moon"], "valid"),
    (["--objective", "cvar:2"], "cvar"),
    (["--iterations", "0"], ">= 1"),
    (["--perturb", "nonsense=0.1"], "valid"),
    (["--resume"], "no checkpoint"),
    (["--controller", "pid", "--tune", "Kd"], "> 0"),
    (["--method", "annealing"], "invalid choice"),
    (["--popsize", "1"], ">= 2"),
    (["--limits", "chatter=x"], "chatter"),
    (["--limits", "bogus=1"], "unknown limit"),
    (["--pareto", "chatter=1.0"], "at least two"),
    (["--pareto", "speed=1,2"], "unknown limit"),
    (["--pareto", "--method", "adam"], "CMA-ES searches only"),
    (["--pareto", "--method", "hybrid"], "CMA-ES searches only"),
    (["--pick", "fastest", "--pareto"], "unknown pick rule"),
    (["--pick", "min-error"], "no Pareto front"),
    (["--horizons", "fast-p2p=x"], "expected seconds or 'full'"),
    (["--horizons", "sine"], "NAME=VALUE"),
    (["--horizons", "fast-p2p=-1"], "positive"),
    (["--horizons", "sine=2"], "not a tuning experiment"),
])
def test_cli_bad_input_exit_2_nothing_written(tmp_path, capsys, extra, needle):
    out = tmp_path / "out"
    try:
        rc = main(TINY_CLI + ["--out", str(out)] + extra)
    except SystemExit as e:  # argparse refuses a choice with exit status 2
        rc = e.code
    assert rc == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_cli_bad_files_exit_2(tmp_path, capsys):
    doc = json.loads(jsonfiles.data_path("plant_params.json").read_text())
    del doc["params"]["beta_e"]
    bad_params = tmp_path / "params.json"
    bad_params.write_text(json.dumps(doc))
    out = tmp_path / "out"
    assert main(TINY_CLI + ["--params", str(bad_params), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "beta_e" in err and "params.json" in err
    g = json.loads(jsonfiles.data_path("gains_arc_paper.json").read_text())
    g["gains"]["kp"] = -1.0
    bad_gains = tmp_path / "gains.json"
    bad_gains.write_text(json.dumps(g))
    assert main(TINY_CLI + ["--init", str(bad_gains), "--out", str(out)]) == 2
    assert "kp" in capsys.readouterr().err
    spec = AcceptanceSpec.load().to_dict()
    spec["chatter"]["du_rms_max_ratio"] = "lots"
    bad_spec = tmp_path / "acc.json"
    bad_spec.write_text(json.dumps(spec))
    assert main(TINY_CLI + ["--accept", str(bad_spec), "--out", str(out)]) == 2
    assert "du_rms_max_ratio" in capsys.readouterr().err
    assert not out.exists()


def test_feasible_verdict_fails_when_a_training_limit_is_exceeded():
    # what `hydroarc tune` and the pipeline print as feasible / infeasible
    from tuning.tune import TuneResult

    def result(g):
        return TuneResult(controller="arc1", gains=None, initial_gains=None, tuned={},
                          initial={}, history=[], initial_loss=1.0, final_loss=1.0,
                          best_iteration=0, validation=None, provenance={}, constraints=g)

    assert result({"hold_u_std fast-p2p 0 kg": -0.2, "chatter sine": -0.01}).feasible
    assert not result({"hold_u_std fast-p2p 0 kg": -0.2, "chatter sine": 0.03}).feasible
    assert not result({"chatter sine": float("nan")}).feasible  # a NaN is never feasible
