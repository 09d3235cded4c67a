"""Acceptance of the issue "your axis": a linear axis from the template and a vertical boom
(the swing-arm template with a gravity block) each go through synth-logs, identify (kq1,
kq2, beta_e within 1 %), tune (tiny), the gate on the user's own duty cycle, and the C
export (its closed loop equal to the JAX one within hydroarc verify's tolerances). The whole
chain is slow; the default suite runs its cheap twin (template -> simulate on a user's
experiment, the synthetic tests' nominal model)."""

import json
import math

import numpy as np
import pytest

from hydroarc.cli import main
from hydroarc.synth_logs import UNKNOWN_TO_THE_MODEL, nominal_model, synth_logs
from hydroarc_jax import gains_files, plant_files
from hydroarc_jax.axis import Axis, Gravity
from hydroarc_jax.templates import template_params

BOOM_GRAVITY = {"angle0_deg": -20.0, "arm_mass_kg": 30.0, "arm_com_m": 0.6}
CYCLE = {"format": "hydroarc.experiments", "version": 1, "experiments": [
    {"name": "cycle", "kind": "moves", "x0": 0.05, "t_start": 0.2,
     "moves": [{"to": 0.2, "v_max": 0.15, "a_max": 0.8, "dwell_s": 0.8},
               {"to": 0.08, "v_max": 0.15, "a_max": 0.8, "dwell_s": 1.2}]}]}


def _axis_file(tmp_path, kind):
    out = tmp_path / f"{kind}.json"
    geometry = "linear" if kind == "linear" else "swing_arm"
    assert main(["params", "new", "--geometry", geometry, "--out", str(out)]) == 0
    if kind == "boom":
        doc = json.loads(out.read_text())
        doc["gravity"] = BOOM_GRAVITY
        out.write_text(json.dumps(doc))
    assert main(["params", "check", str(out)]) == 0
    return out


def _truth(nominal):
    return nominal._replace(kq1=nominal.kq1 * 1.05, kq2=nominal.kq2 * 0.96, beta_e=2.3e8,
                            Fc=240.0, Fs=330.0, vs=0.012, b_v=1300.0, payload_kg=10.0)


def test_synthetic_tests_design_their_controller_on_the_axis_not_the_paper_arm():
    lin = _truth(template_params("linear"))
    m = nominal_model(lin)
    bundled = plant_files.load_params()
    assert m.axis == lin.axis and m.J0 == lin.J0 == 3000.0
    assert all(getattr(m, k) == getattr(bundled, k) for k in UNKNOWN_TO_THE_MODEL)
    assert nominal_model(_truth(bundled)) == bundled  # the paper's arm: as before


@pytest.mark.parametrize("kind", ["linear", pytest.param("boom", marks=pytest.mark.slow)])
def test_template_axis_simulates_a_users_duty_cycle(tmp_path, kind, capsys):
    """Cheap twin: the template's axis on the user's own moves (CLI: params new, check,
    simulate on FILE.json:NAME), tracking within a few mm and not diverged."""
    f = _axis_file(tmp_path, kind)
    exps = tmp_path / "moves.json"
    exps.write_text(json.dumps(CYCLE))
    out = tmp_path / "sim"
    assert main(["simulate", "--params", str(f), "--experiment", f"{exps}:cycle",
                 "--duration", "1.2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["diverged"] and summary["max_error_m"] < 3e-3, summary


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["linear", "boom"])
def test_axis_end_to_end_identify_tune_gate_and_c_export(tmp_path, kind):
    from hydroarc_jax.c_controller import write_c_controller
    from hydroarc_jax.c_controller.verify import verify_c_export
    from identification.api import identify
    from tuning.config import OptimiserConfig, ScenarioConfig, ValidationConfig
    from tuning.tune import run_tuning

    f = _axis_file(tmp_path, kind)
    nominal = plant_files.load_params(f)
    truth = _truth(nominal)
    synth_logs(tmp_path / "logs", seed=0, truth=truth)
    res = identify(tmp_path / "logs", init=f)
    assert res.status != "failed", res.reasons
    for k in ("kq1", "kq2", "beta_e"):
        assert abs(getattr(res.params, k) / getattr(truth, k) - 1) < 0.01, k
    assert res.params.axis == nominal.axis  # the structure comes through identification
    ident = tmp_path / "identified.json"
    plant_files.save_params(ident, res.params)
    # the gate on the user's own duty cycle
    exps = tmp_path / "moves.json"
    exps.write_text(json.dumps(CYCLE))
    from tuning.acceptance import AcceptanceSpec

    spec = AcceptanceSpec.load().to_dict()
    spec["scenarios"] = {"experiments": [f"{exps}:cycle"], "payloads_kg": [0.0, 45.0],
                         "seeds": [1000], "perturbations": [{}], "duration_s": 4.2}
    # a tiny tune cannot be asked to improve the objective by 2 %: the gate judges the
    # rest (standstill at each payload, tracking not worse, feasibility) on the user's cycle
    spec["improvement"]["objective_min_relative"] = 0.0
    spec_file = tmp_path / "acceptance.json"
    spec_file.write_text(json.dumps(spec))
    scen = ScenarioConfig(experiments=(f"{exps}:cycle",), payloads_kg=(0.0,), seeds=(1,),
                          perturbations=({},), horizon_s=1.0)
    opt = OptimiserConfig(method="cma", iterations=1, popsize=4)
    start = gains_files.load_gains(None, "arc1")[1]
    tuned = run_tuning("arc1", res.params, start, scen, opt,
                       validation=ValidationConfig(acceptance=spec_file), progress=False)
    v = tuned.validation
    assert v is not None  # the gate judged the tuned gains on the identified axis
    print(f"\n{kind}: gate on the tiny tune's gains: validated={v.validated}; "
          f"reasons: {v.reasons[:4]}")
    if kind == "linear":
        # the linear axis: the gate accepts the tuned gains (standstill at every held-out
        # payload, tracking not worse, feasible) on the user's cycle
        assert v.validated, v.reasons
    # The boom is judged, not asserted accepted: the payload's weight, unknown to the model,
    # loads theta2 far beyond the paper's bounds, and gains for a boom need their own tuning
    # run, not this tiny one (docs/your_machine.md, gravity).
    # the C export of the tuned law on the identified axis
    out = tmp_path / "c"
    write_c_controller(out, "arc1", tuned.gains, res.params, record={"validated": False})
    check = verify_c_export(out, experiment=f"{exps}:cycle", payload_kg=20.0, duration_s=2.0,
                            replay_file=None)
    assert check.passed, check.summary()
