"""The standstill schedule of the ARC's adaptation (controllers/arc.py, adaptation_schedule).

It guards what it is for: with the paper's gains the arm limit-cycles after fast-p2p at
45 kg (theta2 banging between its projection bounds); slowing the adaptation only while the
reference stands still (gamma_hold = 0.05) makes the standstill quiet, while the moves keep
the full rate: slow-p2p's friction/inertia break-away error at 45 kg stays the paper gains'
(a ten times slower Gamma2 everywhere doubles it). gamma_hold = 1 is the paper's law.
"""

import json

import numpy as np
import pytest

from hydroarc_jax import gains_files, jsonfiles
from hydroarc_jax.controllers.arc import adaptation_schedule
from hydroarc_jax.errors import InputError
from hydroarc_jax.simulate import simulate

PAPER = gains_files.load_gains(None, "arc1")[1]
SCHEDULED = PAPER._replace(gamma_hold=0.05, v_adapt=0.002)
SLOW_G2 = PAPER._replace(gamma=(0.01, 0.015, 0.0, 0.0, 0.0, 0.0))


def test_schedule_values():
    assert float(adaptation_schedule(0.0, 0.05, 0.002)) == pytest.approx(0.05, abs=1e-15)
    assert float(adaptation_schedule(0.002, 0.05, 0.002)) == pytest.approx(
        0.05 + 0.95 * (1 - np.exp(-1.0)), rel=1e-14)
    assert float(adaptation_schedule(0.05, 0.05, 0.002)) == pytest.approx(1.0, abs=1e-12)
    # gamma_hold = 1 is exactly 1 at every speed (the paper's law bit for bit)
    for v in (0.0, 1e-4, 0.3, -0.2):
        assert float(adaptation_schedule(v, 1.0, 0.002)) == 1.0


def _run(gains, experiment):
    return simulate("arc1", experiment, 45.0, gains=gains.as_arrays(), seed=1000).summary


def test_schedule_quiets_the_standstill_and_keeps_the_moves():
    paper = _run(PAPER, "fast-p2p")
    sched = _run(SCHEDULED, "fast-p2p")
    # the paper's law limit-cycles at standstill at 45 kg (removing the schedule fails this)
    assert paper["hold_u_std_V"] > 1.0 and paper["hold_p2_pp_Pa"] > 2.0e6
    assert sched["hold_u_std_V"] < 0.4 and sched["hold_p2_pp_Pa"] < 1.0e6
    # the saturated move itself is unchanged (full rates while the reference moves)
    assert sched["max_error_settled_m"] == pytest.approx(paper["max_error_settled_m"], rel=0.05)

    paper_s = _run(PAPER, "slow-p2p")["max_error_settled_m"]
    sched_s = _run(SCHEDULED, "slow-p2p")["max_error_settled_m"]
    slow_s = _run(SLOW_G2, "slow-p2p")["max_error_settled_m"]
    assert sched_s < 1.1 * paper_s          # ~0.62 against 0.61 mm
    assert slow_s > 1.8 * paper_s           # ~1.30 mm: what a slower Gamma2 everywhere costs


def test_gains_files_without_the_schedule_load_and_bad_values_are_refused(tmp_path):
    doc = json.loads(jsonfiles.data_path("gains_arc_paper.json").read_text())
    assert "gamma_hold" not in doc["gains"]   # a file of the first format version
    g = gains_files.load_gains(jsonfiles.data_path("gains_arc_paper.json"), "arc1")[1]
    assert g.gamma_hold == 1.0 and g.v_adapt == 0.002
    for field, bad in (("gamma_hold", 1.5), ("v_adapt", 0.0), ("gamma_hold", -0.1)):
        d = json.loads(json.dumps(doc))
        d["gains"][field] = bad
        p = tmp_path / "g.json"
        p.write_text(json.dumps(d))
        with pytest.raises(InputError) as e:
            gains_files.load_gains(p, "arc1")
        assert field in str(e.value)
