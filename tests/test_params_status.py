"""A params file whose identification verdict is failed is refused by tune and pipeline
unless --force / force=True (hydroarc_jax.params_verdict.check_params_status); a warning passes. The
params file's `model` block (valve order, sub-steps) reaches `simulate`'s truth plant."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli_harness import check_guarantees, tree
from hydroarc_jax import jsonfiles, params_verdict, plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.plant import PlantConfig

REASONS = ["failed: p1 residual variance is 412x the noise (a unit slip?)",
           "failed: Fc at its plausibility bound (12x the plant file's value)"]


def _params_file(tmp_path, status=None, reasons=(), model=None, name="params.json") -> Path:
    doc = json.loads(jsonfiles.data_path(plant_files.DEFAULT_PARAMS_FILE).read_text())
    if status is not None:
        doc["status"], doc["reasons"] = status, list(reasons)
    if model is not None:
        doc["model"] = model
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


# -- the core function ----------------------------------------------------------------------

def test_check_params_status_raises_on_failed_naming_file_and_reasons(tmp_path):
    path = _params_file(tmp_path, "failed", REASONS)
    with pytest.raises(params_verdict.FailedParamsError) as e:
        params_verdict.check_params_status(path)
    msg = str(e.value)
    assert str(path) in msg and "'failed'" in msg and "--force" in msg
    assert REASONS[0] in msg and REASONS[1] in msg
    assert e.value.reasons == REASONS and e.value.field == "status"
    assert isinstance(e.value, InputError)  # exit 2 in the CLI
    # the loaded document works the same
    with pytest.raises(params_verdict.FailedParamsError):
        params_verdict.check_params_status(json.loads(path.read_text()))


def test_check_params_status_force_warning_ok_and_none(tmp_path):
    failed = _params_file(tmp_path, "failed", REASONS)
    (w,) = params_verdict.check_params_status(failed, force=True)
    assert str(failed) in w and "'failed'" in w and REASONS[1] in w and "--force" in w
    warn = _params_file(tmp_path, "warning", ["warning: a second-order valve was selected"],
                        name="warn.json")
    (w,) = params_verdict.check_params_status(warn)
    assert "'warning'" in w and "second-order valve" in w
    check = params_verdict.check_params_status
    assert check(_params_file(tmp_path, "ok", [], name="ok.json")) == []
    assert check(None) == []                                   # bundled: no verdict
    assert check(plant_files.load_params()) == []              # in memory
    assert params_verdict.params_status(failed) == ("failed", REASONS)


def test_a_damaged_status_field_is_an_input_error(tmp_path):
    bad = _params_file(tmp_path, "great", [], name="bad.json")
    with pytest.raises(InputError, match="unknown identification verdict") as e:
        params_verdict.check_params_status(bad)
    assert e.value.field == "status"
    doc = json.loads(bad.read_text())
    doc["status"], doc["reasons"] = "failed", "not a list"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="list of strings"):
        params_verdict.check_params_status(bad, force=True)


# -- hydroarc tune ------------------------------------------------------------------------

def test_tune_refuses_a_failed_params_file_exit_2_nothing_written(tmp_path):
    path = _params_file(tmp_path, "failed", REASONS)
    out = tmp_path / "tuned"
    rc, _, err = check_guarantees(["tune", "--params", path, "--out", out], tmp_path,
                                  inputs=[path])
    assert rc == 2
    assert not out.exists()
    assert str(path) in err and "field 'status'" in err and REASONS[0] in err
    assert "--force" in err


def test_tune_accepts_a_failed_params_file_with_force(tmp_path):
    # --force passes the status check: the next input check (a missing --init) is what
    # stops this run, so the test does not tune.
    path = _params_file(tmp_path, "failed", REASONS)
    before = tree(tmp_path)
    rc, _, err = check_guarantees(["tune", "--params", path, "--force", "--init",
                                   tmp_path / "missing.json", "--out", tmp_path / "t"],
                                  tmp_path, inputs=[path])
    assert rc == 2 and "missing.json" in err and "file not found" in err
    assert "warning:" in err and "'failed'" in err and REASONS[1] in err
    assert tree(tmp_path) == before


def test_tune_passes_a_warning_params_file_with_the_warning(tmp_path):
    path = _params_file(tmp_path, "warning", ["warning: residuals not white in 3 of 36 series"])
    rc, _, err = check_guarantees(["tune", "--params", path, "--init",
                                   tmp_path / "missing.json", "--out", tmp_path / "t"],
                                  tmp_path, inputs=[path])
    assert rc == 2 and "missing.json" in err          # stopped by --init, not by the status
    assert "warning:" in err and "residuals not white in 3 of 36" in err


def test_tune_builds_its_truth_plant_from_the_model_block(tmp_path):
    # identify writes the valve order it selected; the tuner and its gate simulate that
    # valve (and the file's sub-steps), an in-memory plant keeps the default first order
    from tuning.loss import TRUTH_CONFIG
    from tuning.tune import truth_config

    path = _params_file(tmp_path, "ok", [],
                        model={"valve_order": 2, "n_substeps": 4, "delay_samples": 1})
    cfg = truth_config(path)
    assert (cfg.valve_order, cfg.n_substeps) == (2, 4)
    assert truth_config(None) == TRUTH_CONFIG
    assert truth_config(plant_files.load_params()) == TRUTH_CONFIG

    from tuning.config import OptimiserConfig, ScenarioConfig, ValidationConfig
    from tuning.tune import run_tuning

    scen = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(0.0,), seeds=(1,),
                          perturbations=({},), horizon_s=0.2)
    opt = OptimiserConfig(method="cma", iterations=1, popsize=4)
    runs = [run_tuning("arc1", p, None, scen, opt, validation=ValidationConfig(enabled=False),
                       progress=False) for p in (path, None)]
    assert "second-order" in runs[0].settings["truth_plant"]
    assert "first-order" in runs[1].settings["truth_plant"]
    assert runs[0].initial_loss != runs[1].initial_loss   # a different plant was simulated


# -- hydroarc pipeline (identify stubbed: the test is about the refusal) -------------------

class _FailedIdent:
    status, reasons, warnings, std_errors = "failed", REASONS, [], {}

    def __init__(self):
        self.params = plant_files.load_params()

    def save(self, path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        plant_files.save_params(path, self.params, status=self.status, reasons=self.reasons)

    def write_report(self, out_dir):
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / "report.md").write_text("# failed\n")


class _TuningCalled(Exception):
    pass


def _stub_pipeline(monkeypatch):
    from hydroarc import pipeline

    calls = []

    def run_tuning(*a, **k):
        calls.append(a)
        raise _TuningCalled

    import identification
    import tuning.tune

    # run_pipeline imports its stages when it runs (no JAX for `pipeline --help`): the stubs
    # replace them where they are defined
    monkeypatch.setattr(identification, "identify", lambda logs: _FailedIdent())
    monkeypatch.setattr(tuning.tune, "run_tuning", run_tuning)
    return pipeline, calls


def test_pipeline_stops_before_tuning_on_a_failed_identification(tmp_path, monkeypatch):
    pipeline, calls = _stub_pipeline(monkeypatch)
    said = []
    res = pipeline.run_pipeline(["unused"], tmp_path / "p", log=said.append)
    assert calls == []                                 # never tuned
    assert res.validated is False and res.gains_file is None
    assert res.stopped is not None and REASONS[0] in res.stopped
    assert any("stopped before tuning" in s and REASONS[1] in s for s in said)
    report = (tmp_path / "p" / "report.md").read_text()
    assert "Stopped after the identify stage" in report and REASONS[0] in report
    assert (tmp_path / "p" / "identify" / "params.json").is_file()
    assert not (tmp_path / "p" / "tune").exists()


def test_pipeline_with_force_tunes_on_a_failed_identification(tmp_path, monkeypatch):
    pipeline, calls = _stub_pipeline(monkeypatch)
    said = []
    with pytest.raises(_TuningCalled):
        pipeline.run_pipeline(["unused"], tmp_path / "p", log=said.append, force=True)
    assert len(calls) == 1
    assert any("warning:" in s and "'failed'" in s for s in said)


# -- the model block: simulate's truth plant -----------------------------------------------

def test_model_block_to_plant_config(tmp_path):
    path = _params_file(tmp_path, "warning", [], model={"valve_order": 2, "n_substeps": 6,
                                                        "delay_samples": 1})
    assert plant_files.model_block(path) == {"valve_order": 2, "n_substeps": 6, "delay_samples": 1}
    cfg = plant_files.plant_config_from_params(path)
    assert (cfg.valve_order, cfg.n_substeps) == (2, 6)
    assert plant_files.plant_config_from_params(None) == PlantConfig()
    for bad, field in (({"valve_order": 3}, "model.valve_order"),
                       ({"n_substeps": 0}, "model.n_substeps"),
                       ({"valve_order": 1.5}, "model.valve_order"),
                       ({"delay_samples": True}, "model.delay_samples"),
                       ({"n_substeps": float("nan")}, "model.n_substeps"),
                       ({"valve_order": "2"}, "model.valve_order")):
        p = _params_file(tmp_path, None, model=bad, name="bad.json")
        with pytest.raises(InputError) as e:
            plant_files.plant_config_from_params(p)
        assert e.value.field == field


def test_simulate_uses_the_second_order_valve_of_the_params_file(tmp_path):
    """The same plant values with model.valve_order 2 and without it: the summary names the
    valve simulated, and the rollout differs (the second-order valve lags differently)."""
    first = _params_file(tmp_path, None, name="first.json")
    second = _params_file(tmp_path, "warning", ["warning: second-order valve selected"],
                          model={"valve_order": 2, "n_substeps": 4, "delay_samples": 1},
                          name="second.json")
    runs = {}
    for name, path in (("first", first), ("second", second)):
        out = tmp_path / name
        rc, stdout, err = check_guarantees(["simulate", "--params", path, "--experiment",
                                            "fast-p2p", "--duration", "0.3", "--out", out],
                                           tmp_path, inputs=[path])
        assert rc == 0, err
        runs[name] = (json.loads((out / "summary.json").read_text()), stdout, err)
    s1, out1, _ = runs["first"]
    s2, out2, err2 = runs["second"]
    assert s1["valve_order"] == 1 and "first-order" in s1["truth_plant"]
    assert s2["valve_order"] == 2 and "second-order" in s2["truth_plant"]
    assert "second-order" in out2                      # printed in the summary line
    assert "'warning'" in err2 and "measurement delay of 1 sample" in err2
    assert s1["rms_error_m"] != s2["rms_error_m"]


@pytest.mark.parametrize("via", ["--params", "provenance"])
def test_export_refuses_a_failed_params_file_as_tune_does(tmp_path, via):
    from sealed import save_sealed

    path = _params_file(tmp_path, "failed", REASONS)
    from hydroarc_jax.params import ArcGains

    gains = save_sealed(tmp_path / "gains.json", "arc1", ArcGains(kp=30.0), params_file=path,
                        provenance={"params_file": str(path)} if via == "provenance" else {})
    out = tmp_path / "x.h"
    argv = ["export", gains, "--format", "c-header", "--out", out]
    if via == "--params":
        argv += ["--params", path]
    rc, _, err = check_guarantees(argv, tmp_path, inputs=[path, gains])
    assert rc == 2 and not out.exists()
    assert str(path) in err and "field 'status'" in err and REASONS[0] in err
    rc, _, err = check_guarantees(argv + ["--force"], tmp_path, inputs=[path, gains])
    assert rc == 0
    text = out.read_text()
    assert "#define HYDROARC_VALIDATED 0" in text and "#define HYDROARC_FORCED 1" in text
    assert "'failed'" in text
