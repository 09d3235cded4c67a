"""The validation gate on real rollouts with the bundled acceptance spec: held-out payloads
0-45 kg, seeds 1000/1001, full-length fast-p2p, slow-p2p and sine, valve bandwidth x0.7, x1,
x1.3. Unchanged gains, a limit-cycling set and a chatter-doubling set each fail, for the
reason the report names; export refuses what failed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hydroarc_jax import gains_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.export import load_for_export
from hydroarc_jax.params import ArcGains
from tuning.validate import validate

PAPER = ArcGains()
#: What `make demo` tuned before this round (issue 9): better errors, a limit cycle at rest.
DEMO = ArcGains(kp=28.8, k2s=23.7, k3s=26.8, gamma=(0.0113, 0.443, 0.0, 0.0, 0.0, 0.0))
#: Twice the paper's kp with a 10x slower theta2: no limit cycle, but the command chatters.
CHATTY = ArcGains(kp=40.0, gamma=(0.01, 0.015, 0.0, 0.0, 0.0, 0.0))


def _memoised(evaluate):
    """``tuning.validate.evaluate`` that runs each distinct (gains, settings) once: the paper
    gains are the initial set of all three reports and the tuned set of one (4 of the 6
    evaluations, 90 full-length rollouts each); a repeat gets copies of the first results."""
    import copy

    cache = {}

    def run(controller, gains, *args, rows=None, **kw):
        key = (controller, repr([np.asarray(v, dtype=float).tolist() for v in gains]),
               repr(args), repr(sorted(kw.items())))
        if key not in cache:
            got = []
            cache[key] = (evaluate(controller, gains, *args, rows=got, **kw), got)
        out, got = copy.deepcopy(cache[key])
        if rows is not None:
            rows.extend(got)
        return out

    return run


@pytest.fixture(scope="module")
def reports():
    import tuning.validate as tv

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tv, "evaluate", _memoised(tv.evaluate))
        return {"demo": validate("arc1", DEMO, PAPER), "same": validate("arc1", PAPER, PAPER),
                "chatty": validate("arc1", CHATTY, PAPER)}


def _failed(rep, kind=None):
    return [c for c in rep.acceptance["criteria"]
            if c["judged"] and not c["passed"] and (kind is None or c["kind"] == kind)]


def test_the_gate_runs_what_the_issue_asks(reports):
    s = reports["same"].settings
    assert s["experiments"] == ["slow-p2p", "fast-p2p", "sine"]
    assert s["payloads_kg"] == [0.0, 7.5, 22.5, 37.5, 45.0]
    assert s["seeds"] == [1000, 1001] and s["duration_s"] == "full"
    assert s["perturbations"] == [{}, {"valve_hz": 0.7}, {"valve_hz": 1.3}]
    cells = reports["same"].acceptance["cells"]
    assert all(c["rollouts"] == 6 for c in cells) and len(cells) == 15
    json.dumps(reports["demo"].to_dict(), allow_nan=False)


def test_unchanged_gains_never_validate(reports):
    rep = reports["same"]
    assert not rep.validated and rep.loss_tuned == rep.loss_initial
    assert any(c["kind"] == "objective" for c in _failed(rep))
    # and the paper gains themselves are not quiet (issue 9): they cycle at 6.6-8 Hz at
    # 22.5-45 kg after the fast move, and at 0 kg with the slower valve
    osc = {(c["experiment"], c["payload_kg"]): c for c in _failed(rep, "hold_osc")}
    assert {("fast-p2p", 22.5), ("fast-p2p", 37.5), ("fast-p2p", 45.0)} <= set(osc)
    for c in osc.values():
        assert 6.0 < c["detail"]["hz"] < 8.5 and c["value"] > 1.0


def test_a_limit_cycling_set_fails_though_its_objective_improves(reports):
    """The demo gains improve the held-out objective by 21 % (3.67 -> 2.90: the old gate
    passed them) and track better, yet buzz at 10-13 Hz at rest with a 1.2-4 V command std:
    every standstill cell fails."""
    rep = reports["demo"]
    assert not rep.validated
    assert rep.loss_tuned < 0.8 * rep.loss_initial
    assert not any(c["kind"] == "objective" for c in _failed(rep))
    for kind in ("hold_u_std", "hold_p2_pp", "hold_osc"):
        cells = {(c["experiment"], c["payload_kg"]) for c in _failed(rep, kind)}
        assert cells == {(e, m) for e in ("fast-p2p", "slow-p2p")
                         for m in (0.0, 7.5, 22.5, 37.5, 45.0)}, kind
    for c in _failed(rep, "hold_osc"):
        assert 9.0 < c["detail"]["hz"] < 13.5 and c["detail"]["ratio"] > 10
    for c in _failed(rep, "hold_u_std"):
        assert c["value"] > 1.2
    assert any("hold_u_std" in r for r in rep.reasons)


def test_a_chatter_doubling_set_fails_on_chatter(reports):
    """kp 40 with a slow theta2 does not cycle (no oscillation flagged anywhere), but its
    command increments are about twice the paper gains' on the moves."""
    rep = reports["chatty"]
    assert not rep.validated
    chatter = {c["experiment"]: c for c in _failed(rep, "chatter")}
    assert {"fast-p2p", "slow-p2p"} <= set(chatter)
    assert chatter["fast-p2p"]["detail"]["ratio"] > 1.6
    assert not _failed(rep, "hold_osc")


def test_export_refuses_gains_whose_acceptance_failed(reports, tmp_path):
    rep = reports["demo"]
    path = tmp_path / "gains.json"
    gains_files.save_gains(path, "arc1", DEMO, validated=rep.validated, validation=rep.to_dict())
    with pytest.raises(InputError, match="validated"):
        load_for_export(path)
    # a file claiming "validated": true beside a failed acceptance block is refused too
    doc = json.loads(path.read_text())
    doc["validated"] = True
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="acceptance") as e:
        load_for_export(path)
    assert e.value.field == "validation.acceptance.passed"
    forced = load_for_export(path, force=True)
    assert forced.validated is False and forced.force is True


def test_the_gate_seals_what_it_judged(reports, tmp_path):
    """The seal the gate writes is the one the export recomputes from the file (no change:
    nothing named), and names an edited gain or an edited acceptance spec."""
    from hydroarc_jax import plant_files, seal

    rep = reports["demo"]
    path = tmp_path / "gains.json"
    gains_files.save_gains(path, "arc1", DEMO, validated=rep.validated, validation=rep.to_dict())
    doc = json.loads(path.read_text())
    _, loaded, _ = gains_files.load_gains(path)
    args = (path, "arc1", loaded, plant_files.load_params(), plant_files.plant_structure_of(None),
            1e-3)
    assert seal.check_seal(doc, *args) == []
    assert rep.seal["judged"]["reference_gains"] == seal.gain_values(PAPER)
    assert rep.seal["judged"]["plant_structure"] == {"valve_order": 1, "n_substeps": 4}
    doc["validation"]["acceptance"]["spec"]["improvement"] = 0.0
    assert seal.check_seal(doc, *args) == ["acceptance"]
    doc = json.loads(path.read_text())
    doc["validated"] = True
    assert seal.check_seal(doc, *args) == ["verdict"]
