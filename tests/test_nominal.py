"""The controller's nominal parameters from the plant (controllers/nominal.py,
docs/gains_file.md): the map against a hand computation, the gains-file rule, old pinned
files, and the plant reaching the controller, the export and the generated C."""

import ctypes
import json
import math
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import errors, gains_files, jsonfiles, plant_files, plant
from hydroarc_jax.controllers import SC3, SC4, make_controller
from hydroarc_jax.controllers.nominal import (
    LEAK_MAX_FLOOR,
    THETA3_BOUNDS,
    from_plant,
    nominal_theta,
    resolve_theta,
    theta_box,
)
from hydroarc_jax.params import (
    FROM_PLANT,
    ArcGains,
    ArcValveGains,
    PlantParams,
    SensorParams,
    design_model,
)
from hydroarc_jax.plant import PlantConfig

# A plant away from the default in every term theta3..6 depends on: beta_e +30 %, flow
# gains -15 %, a smaller cap-side volume, leakages (theta6 above the 1/s floor), a return
# pressure; a tiny laminar region so the plant's orifice law is the spec's sqrt.
OTHER = PlantParams(beta_e=2.71e8 * 1.3, kq1=3.59e-8 * 0.85, kq2=3.721e-8 * 0.85, Vh1=4.2e-4,
                    Ctm=3.0e-13, Cem1=1.0e-13, Cem2=2.0e-12, Pr=2.0e5, dp_laminar=1e-3)
#: The gains of a file written before the rule: every entry a number (the paper-era pins).
PINNED = dict(theta0=(0.7, 0.0, 1.0, 0.0, 0.0, 0.0), theta_min=(0.3, -0.1, 0.5, 0.0, 0.0, 0.0),
              theta_max=(1.05, 0.1, 1.5, 1.0, 1.0, 1.0))


def test_nominal_theta_is_the_spec_formula():
    # spec 2: theta3 = beta_e kq1 Sc4 / (Vh1 sqrt(Sc3)), "about 1.0 with the paper's numbers"
    assert nominal_theta(PlantParams()) == pytest.approx(
        (2.71e8 * 3.59e-8 * 0.08588 / (4.995e-4 * math.sqrt(2.8085e6)), 0.0, 0.0, 0.0),
        rel=1e-14)
    assert nominal_theta(PlantParams())[0] == pytest.approx(0.99812, abs=1e-5)
    p = OTHER
    c = p.beta_e / p.Vh1
    assert nominal_theta(p) == pytest.approx(
        (c * p.kq1 * SC4 / math.sqrt(SC3), c * p.Ctm, c * p.Cem1, c * p.Cem2), rel=1e-14)
    # +30 % bulk modulus, -15 % flow gain, 4.995/4.2 the volume
    assert nominal_theta(p)[0] == pytest.approx(0.99812 * 1.3 * 0.85 * 4.995 / 4.2, rel=1e-4)


# -- the scaled model: the controller's x3', x4' are the plant's p1'/Sc3, p2'/Sc3 ----------

def _hand_pressure_rates(p, y, xv):
    """p1', p2' of spec 1.3-1.4 by hand (exact orifice roots)."""
    x, v, p1, p2 = (float(a) for a in y)
    s = lambda d: math.copysign(math.sqrt(abs(d)), d)
    if xv >= 0:
        Q1, Q2 = p.kq1 * xv * s(p.Ps - p1), p.kq2 * xv * s(p2 - p.Pr)
    else:
        Q1, Q2 = p.kq1 * xv * s(p1 - p.Pr), p.kq2 * xv * s(p.Ps - p2)
    dp1 = p.beta_e / (p.Vh1 + p.A1 * x) * (-p.A1 * v - p.Ctm * (p1 - p2) - p.Cem1 * (p1 - p.Pr) + Q1)
    dp2 = p.beta_e / (p.Vh2 - p.A2 * x) * (p.A2 * v + p.Ctm * (p1 - p2) - p.Cem2 * (p2 - p.Pr) - Q2)
    return dp1, dp2


POINTS = ((jnp.array([0.12, 0.05, 2.1e6, 3.3e6]), 2.5),
          (jnp.array([0.20, -0.08, 4.4e6, 1.7e6]), -3.0),
          (jnp.array([0.03, 0.0, 1.0e6, 5.9e6]), 0.7))


def _model_mismatch(gains) -> float:
    """Largest relative difference between the ARC's model x3', x4' (its own scaled model (6)
    with the estimates it starts from) and the hand-computed p1'/Sc3, p2'/Sc3."""
    p = design_model(OTHER)
    ctrl = make_controller("arc1v", gains, p)  # model_rates: the ARC's model, in SI
    worst = 0.0
    for y, xv in POINTS:
        rates = ctrl.model_rates(ctrl.init(y).arc, y, jnp.asarray(xv))
        dp1, dp2 = _hand_pressure_rates(p, y, xv)
        # the plant itself (ideal valve: xv = u_V) against the hand computation
        truth = plant.derivative(jnp.concatenate([y, jnp.zeros(2)]), xv, p,
                                 PlantConfig(valve_order=0))
        np.testing.assert_allclose(np.asarray(truth[2:4]), [dp1, dp2], rtol=1e-9)
        for got, want in ((rates[2] / SC3, dp1 / SC3), (rates[3] / SC3, dp2 / SC3)):
            worst = max(worst, abs(float(got) - want) / abs(want))
    return worst


def test_controller_model_with_nominal_theta_is_the_plant():
    assert _model_mismatch(ArcValveGains()) < 1e-12


def test_controller_model_with_theta3_one_is_not_the_plant():
    # the check fails when the plant does not reach the controller (theta3 = 1, no leakage)
    assert _model_mismatch(ArcValveGains(**PINNED)) > 0.05


@pytest.mark.parametrize("name", ["arc1", "arc2", "arc1v", "arc2v"])
def test_every_arc_starts_from_the_plants_theta(name):
    gains = (ArcValveGains() if name.endswith("v") else ArcGains()).as_arrays()
    st = make_controller(name, gains, OTHER).init(jnp.array([0.05, 0.0, 1.5e6, 2.8e6]))
    theta = st.theta if name in ("arc1", "arc2") else st.arc.theta
    np.testing.assert_allclose(np.asarray(theta), (0.7, 0.0) + nominal_theta(OTHER), rtol=1e-14)


# -- the rule -------------------------------------------------------------------------------

def test_bounds_from_the_plant():
    n3, n4, n5, n6 = nominal_theta(OTHER)
    assert n4 < 0.5 * LEAK_MAX_FLOOR and 2 * n6 > LEAK_MAX_FLOOR  # both branches of the max
    t0, lo, hi = theta_box(ArcGains(), OTHER)
    np.testing.assert_allclose(t0, (0.7, 0.0, n3, n4, n5, n6), rtol=1e-15)
    np.testing.assert_allclose(lo, (0.3, -0.1, THETA3_BOUNDS[0] * n3, 0.0, 0.0, 0.0), rtol=1e-15)
    np.testing.assert_allclose(hi, (1.05, 0.1, THETA3_BOUNDS[1] * n3, 1.0, 1.0, 2.0 * n6),
                               rtol=1e-15)


def test_pinned_entries_are_used_as_given_and_bounds_contain_them():
    t0, lo, hi = theta_box(ArcGains(**PINNED), OTHER)  # a file of before the rule
    np.testing.assert_array_equal(t0, PINNED["theta0"])
    np.testing.assert_array_equal(lo, PINNED["theta_min"])
    np.testing.assert_array_equal(hi, PINNED["theta_max"])
    n3 = nominal_theta(OTHER)[0]
    # theta0 pinned above the plant's box: the box from the plant widens to contain it
    g = ArcGains(theta0=(0.7, 0.0, 2.5 * n3, FROM_PLANT, FROM_PLANT, FROM_PLANT))
    t0, lo, hi = theta_box(g, OTHER)
    assert (t0[2], lo[2], hi[2]) == (2.5 * n3, THETA3_BOUNDS[0] * n3, 2.5 * n3)
    # bounds pinned, theta0 from the plant: the nominal is clipped into the pinned box
    g = ArcGains(theta_min=(0.3, -0.1, 1.3 * n3, 0.0, 0.0, 0.0),
                 theta_max=(1.05, 0.1, 1.4 * n3, 1.0, 1.0, 1.0))
    t0, lo, hi = theta_box(g, OTHER)
    assert t0[2] == pytest.approx(1.3 * n3, rel=1e-15) and hi[2] == pytest.approx(1.4 * n3)


def test_theta_box_is_traceable_and_differentiable():
    f = jax.jit(lambda p: theta_box(ArcGains(), p, jnp)[0][2])
    assert float(f(OTHER)) == pytest.approx(nominal_theta(OTHER)[0], rel=1e-14)
    # d theta3 / d beta_e = theta3 / beta_e (theta3 is linear in beta_e)
    d = jax.grad(f)(OTHER).beta_e
    assert float(d) == pytest.approx(nominal_theta(OTHER)[0] / OTHER.beta_e, rel=1e-12)


def test_resolve_theta_fills_numbers_and_leaves_pid_alone():
    g = resolve_theta(ArcGains(), OTHER)
    assert all(math.isfinite(v) for f in ("theta0", "theta_min", "theta_max")
               for v in getattr(g, f))
    assert from_plant(g) == {} and from_plant(ArcGains()) == {
        "theta0": [2, 3, 4, 5], "theta_min": [2, 3, 4, 5], "theta_max": [2, 3, 4, 5]}
    pid = gains_files.load_gains(None, "pid")[1]
    assert resolve_theta(pid, OTHER) is pid


# -- gains files ----------------------------------------------------------------------------

def _gains_doc(**changes):
    doc = json.loads(jsonfiles.data_path("gains_arc_paper.json").read_text())
    doc["gains"].update(changes)
    return doc


def test_bundled_gains_leave_theta3_to_6_to_the_plant():
    for name in ("arc1", "arc1v"):
        _, g, doc = gains_files.load_gains(None, name)
        assert from_plant(g) == from_plant(ArcGains())
        assert doc["gains"]["theta0"][2:] == [None] * 4
    _, g, _ = gains_files.load_gains(jsonfiles.data_path("gains_arc1_tuned.json"), "arc1")
    assert from_plant(g) == from_plant(ArcGains())


def test_gains_file_null_and_short_lists_load_and_round_trip(tmp_path):
    short = _gains_doc(theta0=[0.7, 0.0], theta_min=[0.3, -0.1], theta_max=[1.05, 0.1])
    g = gains_files.gains_from_dict("arc1", short["gains"], "short.json")
    assert from_plant(g) == from_plant(ArcGains())
    gains_files.save_gains(tmp_path / "g.json", "arc1", g)
    saved = json.loads((tmp_path / "g.json").read_text())["gains"]  # strict JSON: null
    assert saved["theta0"] == [0.7, 0.0, None, None, None, None]
    _, back, _ = gains_files.load_gains(tmp_path / "g.json", "arc1")
    assert from_plant(back) == from_plant(g)
    # an old file with every entry pinned keeps its numbers
    old = gains_files.gains_from_dict("arc1", _gains_doc(**{k: list(v) for k, v in PINNED.items()})["gains"])
    assert from_plant(old) == {} and tuple(old.theta0) == PINNED["theta0"]


@pytest.mark.parametrize("field, value, where", [
    ("theta0", [None, 0.0, None, None, None, None], "theta0[0]"),
    ("theta_min", [0.3, None, None, None, None, None], "theta_min[1]"),
    ("gamma", [0.01, 0.15, None, 0.0, 0.0, 0.0], "gamma[2]"),
    ("gamma", [0.01, 0.15], "gamma"),
    ("theta0", [0.7, 0.0, 1.0], "theta0"),
    ("theta_max", [1.05, 0.1, 0.4, None, None, None], "theta_min"),  # pinned max < min
])
def test_gains_file_nulls_only_where_the_plant_has_a_value(field, value, where):
    doc = _gains_doc(**{field: value})
    if field == "theta_max":
        doc["gains"]["theta_min"] = [0.3, -0.1, 0.5, None, None, None]
    with pytest.raises(errors.InputError) as e:
        gains_files.gains_from_dict("arc1", doc["gains"], "bad.json")
    assert e.value.field == where and "bad.json" in str(e.value)


# -- the plant reaches the tracking ----------------------------------------------------------

def test_a_plant_far_from_the_default_is_tracked_better_with_its_nominal():
    """Design model (exact sensors, ideal valve) with beta_e x0.6: theta3 = 0.60. With the
    plant's nominal the slow move is tracked within 0.42 mm; with theta3 = 1 (the constant
    of the paper-era files, bounds [0.5, 1.5]) the error is above 0.5 mm."""
    from hydroarc_jax.simulate import simulate

    p = design_model(PlantParams(beta_e=2.71e8 * 0.6))
    err = {}
    for label, g in (("nominal", ArcGains()), ("theta3=1", ArcGains(**PINNED))):
        r = simulate("arc1", "slow-p2p", 0.0, params=p, gains=g,
                     sensor_params=SensorParams.ideal(), config=PlantConfig(valve_order=0))
        err[label] = r.summary["max_error_m"]
    assert err["nominal"] < 0.42e-3 and err["theta3=1"] > 0.5e-3, err


# -- the generated C controller --------------------------------------------------------------

@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not found on PATH")
def test_c_controller_starts_from_the_plants_theta(tmp_path):
    from hydroarc_jax.c_controller import write_c_controller

    write_c_controller(tmp_path / "c", "arc1", ArcGains(), OTHER)
    header = (tmp_path / "c" / "hydroarc_controller.h").read_text()
    assert "THETA0_2" in header
    lib = tmp_path / "lib.so"
    r = subprocess.run(["gcc", "-std=c99", "-O0", "-shared", "-fPIC", "-o", str(lib),
                        str(tmp_path / "c" / "hydroarc_controller.c"), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    c = ctypes.CDLL(str(lib))
    c.hydroarc_state_size.restype = ctypes.c_size_t
    c.hydroarc_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
    n = c.hydroarc_state_size() // 8
    state = (ctypes.c_double * n)()
    raw = (ctypes.c_double * 4)(0.05, 0.0, 1.5e6, 2.8e6)
    c.hydroarc_init(state, raw, 0.05)
    # the public struct: est[3], ref[3], then the ARC state (theta[6], m0b_fixed)
    theta = np.array(state[6:12])
    np.testing.assert_allclose(theta, (0.7, 0.0) + nominal_theta(OTHER), rtol=1e-15)


# -- identify -> tune -> export ------------------------------------------------------------

#: The plant of the issue's check: beta_e +30 %, flow gains -15 % (theta3 = 1.103).
SHIFTED = PlantParams(beta_e=2.71e8 * 1.3, kq1=3.59e-8 * 0.85, kq2=3.721e-8 * 0.85)
TINY_TUNE = ["tune", "--experiments", "fast-p2p", "--payloads-kg", "0", "--seeds", "1",
             "--perturb", "none", "--horizon-s", "0.3", "--popsize", "4", "--quiet",
             "--iterations", "1", "--no-plots"]


def _tune_and_export(params_file, tmp_path):
    """`hydroarc tune` (tiny) on ``params_file`` from the bundled gains, then the JSON export
    (forced: the tiny gate cannot validate). Returns (gains.json document, export document)."""
    from conftest import write_tiny_acceptance

    from hydroarc.cli import main
    from hydroarc_jax.export import export_gains

    out = tmp_path / "tune"
    spec = write_tiny_acceptance(tmp_path)
    assert main(TINY_TUNE + ["--params", str(params_file), "--accept", str(spec),
                             "--out", str(out)]) == 0
    gains_doc = json.loads((out / "gains.json").read_text())
    text = export_gains(out / "gains.json", "json", force=True)  # the plant: provenance's file
    return gains_doc, json.loads(text)


def test_tune_then_export_carries_the_plants_theta(tmp_path):
    params_file = tmp_path / "identified.json"
    plant_files.save_params(params_file, SHIFTED)
    gains_doc, exported = _tune_and_export(params_file, tmp_path)
    # the tuned file still leaves theta3..6 to the plant (it is portable to a re-identified
    # plant); the export writes this plant's numbers and its bulk modulus
    assert gains_doc["gains"]["theta0"][2:] == [None] * 4
    n = nominal_theta(SHIFTED)
    assert n[0] == pytest.approx(0.99812 * 1.3 * 0.85, rel=1e-4)
    assert exported["adaptation"]["theta0"][2:] == list(n)
    assert exported["adaptation"]["theta_max"][2] == pytest.approx(1.5 * n[0], rel=1e-15)
    assert exported["plant"]["beta_e"] == SHIFTED.beta_e
    assert {"Ctm", "Cem1", "Cem2"} <= set(exported["plant"])


@pytest.mark.slow
def test_identify_tune_export_gives_the_identified_theta3(tmp_path):
    """The chain as a user runs it: logs of a plant with beta_e +30 % and kq -15 %, identified,
    tuned (tiny), exported: theta3 of the export is the identified plant's, within 1 % of the
    truth's."""
    from hydroarc.run_plan import default_truth
    from hydroarc.synth_logs import synth_logs
    from identification import identify

    truth = default_truth()._replace(beta_e=SHIFTED.beta_e, kq1=SHIFTED.kq1, kq2=SHIFTED.kq2)
    logs = synth_logs(tmp_path / "logs", truth=truth)
    ident = identify(logs)
    assert ident.status != "failed", ident.reasons
    params_file = tmp_path / "identified.json"
    ident.save(params_file)
    _, exported = _tune_and_export(params_file, tmp_path)
    got = exported["adaptation"]["theta0"][2]
    assert got == nominal_theta(plant_files.load_params(params_file))[0]
    assert got == pytest.approx(nominal_theta(truth)[0], rel=0.01)
    assert nominal_theta(truth)[0] == pytest.approx(1.103, abs=1e-3)
