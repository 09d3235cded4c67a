"""The gate judging one controller against another controller's gains: the machine runs
ARC1 (the paper's gains), ARC1-V is tuned, and "no worse than what the machine runs" means
no worse than ARC1 with those gains (this was refused: "gains are for 'arc1', not for
'arc1v'")."""

import numpy as np

from hydroarc_jax import gains_files, jsonfiles, plant_files
from tuning.config import CheckpointConfig, OptimiserConfig, ScenarioConfig, ValidationConfig
from tuning.gain_space import GainSpace
from tuning.problem import TuningProblem
from tuning.tune import gains_controller, run_tuning
from tuning.validate import validate

from conftest import write_tiny_acceptance

PAPER = jsonfiles.data_path("gains_arc_paper.json")
TINY = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(0.0,), seeds=(1,),
                      perturbations=({},), horizon_s=0.3)


def test_the_reference_file_names_its_controller():
    assert gains_controller(PAPER, "arc1v") == "arc1"
    assert gains_controller(jsonfiles.data_path("gains_arc1v.json"), "arc1") == "arc1v"


def test_gate_against_another_controllers_gains(tmp_path):
    spec = write_tiny_acceptance(tmp_path)
    arc1 = gains_files.load_gains(PAPER, "arc1")[1]
    arc1v = gains_files.load_gains(jsonfiles.data_path("gains_arc1v.json"), "arc1v")[1]
    cross = validate("arc1v", arc1v, arc1, experiments=["fast-p2p"], acceptance=spec,
                     reference_controller="arc1")
    own = validate("arc1", arc1, arc1, experiments=["fast-p2p"], acceptance=spec)
    # the reference column is ARC1 with the paper's gains, whatever is tuned
    assert cross.loss_initial == own.loss_initial
    assert cross.initial["fast-p2p"]["mean_max_error_m"] == own.initial["fast-p2p"]["mean_max_error_m"]
    assert cross.tuned["fast-p2p"]["loss"] != own.tuned["fast-p2p"]["loss"]


def test_relative_limits_from_another_controllers_gains():
    arc1 = gains_files.load_gains(PAPER, "arc1")[1]
    space_v = GainSpace.create("arc1v", gains_files.load_gains(jsonfiles.data_path("gains_arc1v.json"), "arc1v")[1])
    params = plant_files.load_params()
    cross = TuningProblem.create("arc1v", params, space_v, TINY, block=2, reference=arc1,
                                 reference_controller="arc1")
    own = TuningProblem.create("arc1", params, GainSpace.create("arc1", arc1), TINY, block=2)
    np.testing.assert_array_equal(cross.reference, own.reference)
    assert cross.reference_f == own.initial_f


def test_tune_arc1v_against_the_paper_arc1_gains(tmp_path):
    """The run the issue found refused, through run_tuning: the result records which
    controller the reference is for."""
    r = run_tuning("arc1v", None, None, TINY,
                   OptimiserConfig(iterations=1, popsize=2, sigma0=0.1),
                   CheckpointConfig(None),
                   ValidationConfig(acceptance=write_tiny_acceptance(tmp_path),
                                    reference_gains=str(PAPER)), progress=False)
    assert r.reference_controller == "arc1" and r.provenance["reference_controller"] == "arc1"
    assert type(r.reference_gains).__name__ == "ArcGains"
