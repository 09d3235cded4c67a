"""The acceptance spec (file format, errors naming file and field), move feasibility, and the
evaluation on synthetic scenario rows (no rollouts: fast)."""

from __future__ import annotations

import copy
import json

import pytest

from hydroarc_jax import jsonfiles, plant_files
from hydroarc_jax.errors import InputError
from tuning.acceptance import (AcceptanceSpec, Scenarios, Target, evaluate_acceptance,
                               feasibility_table, move_demand)


def test_bundled_default_loads_and_round_trips():
    spec = AcceptanceSpec.load()
    assert spec.source.startswith("bundled default")
    sc = spec.scenarios
    assert sc.experiments == ("fast-p2p", "slow-p2p", "sine")
    assert sc.payloads_kg == (0.0, 7.5, 22.5, 37.5, 45.0)
    assert sc.perturbation_dicts() == [{}, {"valve_hz": 0.7}, {"valve_hz": 1.3}]
    assert sc.duration_s is None  # full length
    assert spec.standstill.hold_u_std_max_V == 0.4 and spec.standstill.hold_p2_pp_max_Pa == 1e6
    assert spec.du_rms_max_ratio == 1.1 and spec.objective_min_relative > 0
    assert AcceptanceSpec.from_dict(spec.to_dict(), source=spec.source) == spec
    # the in-code defaults are the bundled file's numbers (one source of truth per number)
    d = AcceptanceSpec()
    assert (d.scenarios, d.standstill, d.tracking, d.du_rms_max_ratio,
            d.saturation_max_increase, d.objective_min_relative, d.force_margin) == (
        spec.scenarios, spec.standstill, spec.tracking, spec.du_rms_max_ratio,
        spec.saturation_max_increase, spec.objective_min_relative, spec.force_margin)


def _doc():
    return json.loads(jsonfiles.data_path("acceptance.json").read_text())


@pytest.mark.parametrize("edit,field", [
    (lambda d: d.update(format="x"), "format"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d.update(bogus=1), "bogus"),
    (lambda d: d["standstill"].update(hold_u_std_max_V="0.4"), "standstill.hold_u_std_max_V"),
    (lambda d: d["standstill"].update(hold_u_std_max_V=-1), "standstill.hold_u_std_max_V"),
    (lambda d: d["standstill"].update(typo=1), "standstill.typo"),
    (lambda d: d["chatter"].update(du_rms_max_ratio=0), "chatter.du_rms_max_ratio"),
    (lambda d: d["scenarios"].update(experiments=["fast-p2p", "moon"]), "scenarios.experiments[1]"),
    (lambda d: d["scenarios"].update(payloads_kg=[0, -1]), "scenarios.payloads_kg[1]"),
    (lambda d: d["scenarios"].update(seeds=[1.5]), "scenarios.seeds[0]"),
    (lambda d: d["scenarios"].update(perturbations=[{"valve_mhz": 0.7}]),
     "scenarios.perturbations[0].valve_mhz"),
    (lambda d: d["scenarios"].update(perturbations=[{"valve_hz": 0}]),
     "scenarios.perturbations[0].valve_hz"),
    (lambda d: d["improvement"].update(targets=[{"experiment": "sine", "min_relative": 2}]),
     "improvement.targets[0].min_relative"),
    (lambda d: d["improvement"].update(targets=[{"experiment": "sine", "metric": "x",
                                                 "min_relative": 0.1}]),
     "improvement.targets[0].metric"),
    (lambda d: d["tracking"].update(settled="yes"), "tracking.settled"),
])
def test_bad_spec_fields_are_input_errors_naming_file_and_field(tmp_path, edit, field):
    doc = _doc()
    edit(doc)
    path = tmp_path / "acc.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as e:
        AcceptanceSpec.load(path)
    assert e.value.field == field and str(path) in str(e.value)


def test_a_user_file_overrides_and_keeps_the_rest(tmp_path):
    doc = {"format": "hydroarc.acceptance", "version": 1,
           "standstill": {"hold_u_std_max_V": 0.3},
           "improvement": {"targets": [{"experiment": "fast-p2p", "min_relative": 0.3}]}}
    path = tmp_path / "acc.json"
    path.write_text(json.dumps(doc))
    spec = AcceptanceSpec.load(path)
    assert spec.standstill.hold_u_std_max_V == 0.3
    assert spec.standstill.hold_p2_pp_max_Pa == 1e6  # the default kept
    assert spec.targets == (Target("fast-p2p", "max_error_settled", 0.3, "feasible"),)
    assert spec.source == str(path)


def test_feasibility_says_which_moves_the_cylinder_can_make():
    """The fast move needs more force than the cylinder gives from 22.5 kg on (demand > 1:
    the valve saturates whatever the gains; measured 0.51, 0.68, 1.01, 1.34, 1.51 at 0, 7.5,
    22.5, 37.5, 45 kg); the slow move and the sine need under a quarter of it everywhere."""
    p = plant_files.load_params()
    demand = [move_demand("fast-p2p", p, m) for m in (0.0, 7.5, 22.5, 37.5, 45.0)]
    assert [round(d, 2) for d in demand] == [0.51, 0.68, 1.01, 1.34, 1.51]
    table = feasibility_table(["fast-p2p", "slow-p2p", "sine"], [0.0, 7.5, 22.5, 45.0], p, 0.9)
    feas = {(r["experiment"], r["payload_kg"]): r["feasible"] for r in table}
    assert [feas["fast-p2p", m] for m in (0.0, 7.5, 22.5, 45.0)] == [True, True, False, False]
    assert all(feas["slow-p2p", m] and feas["sine", m] for m in (0.0, 7.5, 22.5, 45.0))
    assert max(r["demand"] for r in table if r["experiment"] != "fast-p2p") < 0.25


# -- evaluation on synthetic rows ------------------------------------------------------------

QUIET = dict(max_error=2e-3, rms_error=5e-4, max_error_settled=1.8e-3, rms_error_settled=5e-4,
             du_rms=0.6, saturation_fraction=0.0, diverged=False, diverged_step=-1,
             diverged_cause=0, hold_samples=2433, hold_u_std=0.27, hold_p1_pp=3e5,
             hold_p2_pp=4e5, hold_osc_amp=0.05, hold_osc_hz=9.5, hold_osc_floor=0.02,
             hold_pinned_fraction=0.0)
SPEC = AcceptanceSpec(scenarios=Scenarios(experiments=("fast-p2p", "sine"),
                                          payloads_kg=(0.0, 45.0), seeds=(1000,),
                                          perturbations=((), (("valve_hz", 0.7),))))
FEAS = [{"experiment": e, "payload_kg": m, "demand": 0.5 if m == 0 or e == "sine" else 1.5,
         "feasible": m == 0 or e == "sine"} for e in ("fast-p2p", "sine") for m in (0.0, 45.0)]


def _rows(**over):
    rows = []
    for e in ("fast-p2p", "sine"):
        for m in (0.0, 45.0):
            for pert in ({}, {"valve_hz": 0.7}):
                r = {"experiment": e, "payload_kg": m, "perturbation": pert, "seed": 1000,
                     **QUIET}
                if e == "sine":
                    r["hold_samples"] = 0
                rows.append(r)
    for r in rows:
        for k, v in over.items():
            r[k] = v(r) if callable(v) else v
    return rows


def _eval(tuned, initial, lt=0.9, li=1.0, **kw):
    return evaluate_acceptance(SPEC, tuned, initial, loss_tuned=lt, loss_initial=li,
                               feasibility=FEAS, **kw)


def _failed_kinds(rep):
    return sorted({c.kind for c in rep.failed})


def test_better_quiet_gains_pass_and_every_criterion_is_listed():
    initial = _rows()
    tuned = _rows(max_error_settled=1.5e-3, rms_error_settled=4e-4, du_rms=0.62)
    rep = _eval(tuned, initial)
    assert rep.passed, rep.reasons()
    kinds = {c.kind for c in rep.criteria}
    assert kinds == {"diverged", "hold_u_std", "hold_p2_pp", "hold_osc", "hold_pinned",
                     "max_error", "rms_error", "chatter", "saturation", "objective",
                     "coverage_hold", "coverage_length"}
    # standstill only where there is a hold window (not the sine), per (experiment, payload)
    assert {(c.experiment, c.payload_kg) for c in rep.criteria if c.kind == "hold_u_std"} == {
        ("fast-p2p", 0.0), ("fast-p2p", 45.0)}
    d = rep.to_dict()
    assert d["passed"] is True and d["failed"] == [] and len(d["criteria"]) == len(rep.criteria)
    json.dumps(d, allow_nan=False)  # the block goes into gains.json as strict JSON


def test_unchanged_gains_fail_on_the_objective_only():
    rows = _rows()
    rep = _eval(rows, copy.deepcopy(rows), lt=1.0, li=1.0)
    assert not rep.passed and _failed_kinds(rep) == ["objective"]
    # a 1 % improvement is not the 2 % margin either
    assert _failed_kinds(_eval(rows, copy.deepcopy(rows), lt=0.99, li=1.0)) == ["objective"]
    # and no objective given is a failure, not a pass
    rep = evaluate_acceptance(SPEC, rows, copy.deepcopy(rows), feasibility=FEAS)
    assert _failed_kinds(rep) == ["objective"]


def test_a_limit_cycle_fails_standstill():
    tuned = _rows()
    for r in tuned:
        if r["experiment"] == "fast-p2p" and r["payload_kg"] == 45.0 and r["perturbation"]:
            r.update(hold_u_std=2.2, hold_p2_pp=2.0e6, hold_osc_amp=3.0, hold_osc_hz=11.5,
                     hold_osc_floor=0.17, hold_pinned_fraction=0.6)
    rep = _eval(tuned, _rows())
    assert _failed_kinds(rep) == ["hold_osc", "hold_p2_pp", "hold_u_std"]
    osc = next(c for c in rep.failed if c.kind == "hold_osc")
    assert (osc.experiment, osc.payload_kg) == ("fast-p2p", 45.0)
    assert osc.detail["hz"] == 11.5 and osc.detail["worst"]["perturbation"] == "valve_hz x0.7"


def test_the_oscillation_flag_needs_amplitude_and_a_peak_over_the_floor():
    base = _rows()
    loud_noise = _rows(hold_osc_amp=0.5, hold_osc_floor=0.2)  # broadband: ratio 2.5
    assert "hold_osc" not in _failed_kinds(_eval(loud_noise, base))
    tiny_line = _rows(hold_osc_amp=0.1, hold_osc_floor=0.005)  # a clean line, but 0.1 V
    assert "hold_osc" not in _failed_kinds(_eval(tiny_line, base))
    line = _rows(hold_osc_amp=0.3, hold_osc_floor=0.02)
    assert "hold_osc" in _failed_kinds(_eval(line, base))


def test_chatter_doubling_and_more_saturation_fail():
    rep = _eval(_rows(du_rms=1.3), _rows())
    assert _failed_kinds(rep) == ["chatter"]
    assert {c.experiment for c in rep.failed} == {"fast-p2p", "sine"}
    assert _failed_kinds(_eval(_rows(du_rms=0.65), _rows())) == []  # 1.08x: allowed
    assert _failed_kinds(_eval(_rows(saturation_fraction=0.02), _rows())) == ["saturation"]


def test_tracking_regressions_count_only_where_the_move_is_feasible():
    # worse at 45 kg on every experiment: the fast move there is infeasible (not judged),
    # the sine at 45 kg is a regression
    worse = lambda r: 3e-3 if r["payload_kg"] == 45.0 else r["max_error_settled"]
    rep = _eval(_rows(max_error_settled=worse), _rows())
    failed = [(c.kind, c.experiment, c.payload_kg) for c in rep.failed]
    assert failed == [("max_error", "sine", 45.0)]
    fast45 = next(c for c in rep.criteria if c.kind == "max_error"
                  and (c.experiment, c.payload_kg) == ("fast-p2p", 45.0))
    assert fast45.judged is False and "infeasible" in fast45.detail["note"]
    # within the tolerance (5 % + 0.1 mm) is no regression
    ok = _rows(max_error_settled=lambda r: r["max_error_settled"] * 1.05 + 0.9e-4)
    assert "max_error" not in _failed_kinds(_eval(ok, _rows()))


def test_divergence_and_coverage():
    div = _rows(diverged=lambda r: r["payload_kg"] == 0.0 and r["experiment"] == "sine",
                diverged_cause=lambda r: 1 if r["diverged"] else 0,
                diverged_step=lambda r: 17 if r["diverged"] else -1)
    rep = _eval(div, _rows())
    c = next(c for c in rep.failed if c.kind == "diverged")
    assert c.detail["diverged"][0]["cause"] == 1 and c.detail["diverged"][0]["step"] == 17
    # no hold window anywhere: standstill not checked -> coverage fails
    nohold = _rows(hold_samples=0)
    assert "coverage_hold" in _failed_kinds(_eval(nohold, _rows(hold_samples=0)))
    # the spec asks for full length; rows simulated for 2 s are not that
    assert "coverage_length" in _failed_kinds(_eval(_rows(), _rows(), duration_s=2.0))


def test_improvement_targets():
    spec = AcceptanceSpec(scenarios=SPEC.scenarios,
                          targets=(Target("fast-p2p", "max_error_settled", 0.3),))
    initial = _rows()
    tuned = _rows(max_error_settled=lambda r: r["max_error_settled"] * 0.8)  # -20 %
    rep = evaluate_acceptance(spec, tuned, initial, loss_tuned=0.9, loss_initial=1.0,
                              feasibility=FEAS)
    t = next(c for c in rep.criteria if c.kind == "target")
    assert not t.passed and t.detail["payloads"] == [0.0]  # feasible payloads only
    assert t.value == pytest.approx(0.8 * t.reference)
    tuned = _rows(max_error_settled=lambda r: r["max_error_settled"] * 0.6)
    rep = evaluate_acceptance(spec, tuned, initial, loss_tuned=0.9, loss_initial=1.0,
                              feasibility=FEAS)
    assert rep.passed, rep.reasons()
