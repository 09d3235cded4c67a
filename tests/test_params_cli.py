"""``hydroarc params new`` / ``params check``: the templates load, simulate-ready and
plausible; every plausibility check fails on a bad plant and names the field."""

import json
import math

import numpy as np
import pytest

from hydroarc.cli import main
from hydroarc_jax import plant_files as io
from hydroarc_jax.axis import Axis, Gravity
from hydroarc_jax.params import NUMERIC_FIELDS, PlantParams
from hydroarc_jax.plausibility import check_plausibility, hydraulic_frequency_hz
from hydroarc_jax.templates import TEMPLATE_KINDS, params_template, template_params


@pytest.mark.parametrize("kind", TEMPLATE_KINDS)
def test_templates_are_complete_documented_and_plausible(tmp_path, kind, capsys):
    out = tmp_path / f"{kind}.json"
    assert main(["params", "new", "--geometry", kind, "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    p = io.load_params(out)
    assert p.axis.kind == kind
    docs = doc["params"]["_doc"]
    for k in doc["params"]:
        if not k.startswith("_"):
            assert k in docs and "plausible" in docs[k], k  # unit; meaning; range
            assert docs[k].split(":")[0], k
    skipped = {"a", "b", "L0"} if kind != "swing_arm" else set()
    assert set(NUMERIC_FIELDS) - skipped == {k for k in doc["params"] if k[0] != "_"}
    assert check_plausibility(p) == []
    assert main(["params", "check", str(out)]) == 0
    assert "plausible" in capsys.readouterr().out


def test_table_template_is_the_paper_arm_measured():
    p = template_params("table")
    from hydroarc_jax.plausibility import _lever

    x = np.linspace(0, 0.279, 57)
    _, dq_tab = _lever(p, x)
    _, dq_arm = _lever(PlantParams(), x)
    # 10 mm between points: within 0.5 % of the closed form (the most at x = 0, where the
    # triangle curves most); 0.1 % from mid stroke on
    np.testing.assert_allclose(dq_tab, dq_arm, rtol=5e-3)
    np.testing.assert_allclose(dq_tab[28:], dq_arm[28:], rtol=1e-3)


def test_hydraulic_frequency_of_a_linear_axis_by_hand():
    p = PlantParams(J0=500.0, axis=Axis(kind="linear"))
    x = 0.1
    k = p.beta_e * (p.A1**2 / (p.Vh1 + p.A1 * x) + p.A2**2 / (p.Vh2 - p.A2 * x))
    assert hydraulic_frequency_hz(p, x, 20.0) == pytest.approx(
        math.sqrt(k / 520.0) / (2 * math.pi), rel=1e-12)


BAD = [
    (dict(A2=2.5e-3), "A2"),
    (dict(Vh2=2.0e-4), "Vh2"),  # below the swept volume A2 stroke = 3.0e-4
    (dict(Vh1=1.0e-6), "Vh1"),  # a dead volume of 0.2 % of the swept one
    (dict(Vh1=0.05), "Vh1"),  # 88 x the swept volume
    (dict(Pr=3.0e6), "Pr"),
    (dict(Ps=100e6), "Ps"),
    (dict(valve_hz=2.0), "valve_hz"),
    (dict(stroke=0.3682), "L0"),  # the triangle nearly folds flat at the end of the stroke
    (dict(J0=0.05, valve_hz=2000.0, axis=Axis(kind="linear")), "beta_e"),  # 50 g: ~1 kHz
    (dict(f_dist=7000.0), "f_dist"),  # 95 % of what the rod side holds
    (dict(f_dist=-11000.0), "f_dist"),  # 79 % of the cap side: plausible, see below
    (dict(axis=Axis(gravity=Gravity(angle0=0.0, arm_mass=400.0, arm_com=1.0))), "gravity"),
]


@pytest.mark.parametrize("changes,field", BAD, ids=[f for _, f in BAD])
def test_each_check_fails_on_an_implausible_plant(changes, field):
    p = PlantParams()._replace(**changes)
    found = check_plausibility(p)
    if changes.get("f_dist") == -11000.0:
        assert found == []
        return
    assert [f.field for f in found] == [field], [str(f) for f in found]


def test_check_exits_1_with_reasons_and_2_on_a_file_that_does_not_load(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    io.save_params(bad, PlantParams(valve_hz=2.0))
    assert main(["params", "check", str(bad)]) == 1
    assert "valve_hz" in capsys.readouterr().err
    doc = io.params_document(PlantParams())
    doc["params"]["A1"] = -1.0
    bad.write_text(json.dumps(doc))
    assert main(["params", "check", str(bad)]) == 2
    assert "A1" in capsys.readouterr().err


def test_a_vertical_boom_from_the_swing_arm_template(tmp_path):
    doc = params_template("swing_arm")
    doc["gravity"] = {"angle0_deg": -30.0, "arm_mass_kg": 50.0, "arm_com_m": 0.8}
    f = tmp_path / "boom.json"
    f.write_text(json.dumps(doc))
    p = io.load_params(f)
    assert p.axis.gravity == Gravity(math.radians(-30.0), 50.0, 0.8)
    assert check_plausibility(p) == []
