"""One plant per run: the tuning, its gate and the pipeline's comparison simulate the plant
the params file describes, its model block (valve order) included, in memory too; a tuning
run writes nothing outside its output folder (pycma's ./outcmaes/)."""

import numpy as np
import pytest
from conftest import write_tiny_acceptance

from hydroarc_jax import errors, gains_files, jsonfiles, plant_files
from hydroarc_jax.params import PlantParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.simulate import simulate
from tuning.config import OptimiserConfig, ScenarioConfig, ValidationConfig
from tuning.tune import run_tuning
from tuning.validate import validate

# A slow, underdamped second-order valve: far from the first-order 10 Hz default, so a stage
# that drops the model block shows in every number.
SECOND = PlantParams(valve_hz=7.0, valve_zeta=0.25)
SECOND_TEXT = "second-order 7 Hz valve (zeta 0.25)"
SCEN = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(0.0,), seeds=(1,),
                      perturbations=({},), horizon_s=0.3)
OPT = OptimiserConfig(method="cma", iterations=1, popsize=4)


@pytest.fixture
def second_order_file(tmp_path):
    path = tmp_path / "params.json"
    plant_files.save_params(path, SECOND, model={"valve_order": 2})
    return path


def test_pipeline_comparison_simulates_the_files_structure(second_order_file):
    from hydroarc.pipeline import compare_cases

    gains = gains_files.load_gains(None, "arc1")[1]
    rows, _ = compare_cases(second_order_file, {"ref": ("arc1", gains, "arc1 reference")},
                            [("slow-p2p", 0.0)])
    s = rows[0]["ref"]
    assert s["valve_order"] == 2 and s["truth_plant"].startswith(SECOND_TEXT)
    by_hand = simulate("arc1", "slow-p2p", 0.0, params=SECOND, gains=gains, seed=1000,
                       config=PlantConfig(valve_order=2)).summary
    first = simulate("arc1", "slow-p2p", 0.0, params=SECOND, gains=gains, seed=1000).summary
    assert s["max_error_m"] == by_hand["max_error_m"]
    assert s["max_error_m"] != first["max_error_m"]  # the first-order valve: another plant


def _tune(params, spec):
    return run_tuning("arc1", params, None, SCEN, OPT,
                      validation=ValidationConfig(acceptance=spec), progress=False)


def test_tuning_and_its_gate_run_the_files_structure(second_order_file, tmp_path,
                                                     monkeypatch):
    """Run in an empty working folder: pycma must write nothing there (no ./outcmaes/)."""
    spec = write_tiny_acceptance(tmp_path)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    res = _tune(second_order_file, spec)
    assert list(cwd.iterdir()) == []
    assert res.settings["truth_plant"].startswith(SECOND_TEXT)
    # the gate judged the second-order plant: its numbers are those of validate() on it
    paper = gains_files.load_gains(None, "arc1")[1]
    by_hand = validate("arc1", res.gains, paper, SECOND, experiments=["fast-p2p"],
                       acceptance=spec, config=PlantConfig(valve_order=2))
    assert res.validation.loss_initial == by_hand.loss_initial


@pytest.mark.slow
def test_in_memory_document_tunes_the_same_plant_bare_params_do_not(second_order_file,
                                                                    tmp_path):
    """The file's document in memory is the same run as the file; bare PlantParams carry no
    structure (the default first-order valve): another plant, other numbers."""
    spec = write_tiny_acceptance(tmp_path)
    runs = {label: _tune(params, spec) for label, params in (
        ("file", second_order_file), ("document", jsonfiles.read_json(second_order_file)),
        ("bare", SECOND))}
    assert runs["document"].settings["truth_plant"].startswith(SECOND_TEXT)
    assert runs["bare"].settings["truth_plant"].startswith("first-order 7 Hz valve")
    assert runs["document"].validation.loss_initial == runs["file"].validation.loss_initial
    np.testing.assert_array_equal(np.asarray(runs["document"].gains.kp),
                                  np.asarray(runs["file"].gains.kp))
    assert runs["bare"].validation.loss_initial != runs["file"].validation.loss_initial


def test_a_params_document_is_checked_like_a_file():
    with pytest.raises(errors.InputError, match="params"):
        plant_files.resolve_params({"format": "hydroarc.plant_params"})
    doc = plant_files.params_document(SECOND, model={"valve_order": 7})
    with pytest.raises(errors.InputError) as e:
        plant_files.resolve_params(doc)
    assert e.value.field == "model.valve_order"
    p, source, sha = plant_files.resolve_params(plant_files.params_document(SECOND, model={"valve_order": 2}))
    assert p == SECOND and source == "in-memory params document" and len(sha) == 64
