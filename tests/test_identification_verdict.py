"""The fit-quality verdict and held parameters.

Unit slips that get past the loader (the logs are handed over as arrays) must not come back
``ok``; the verdict and its reasons are saved in params.json and shown in the report. A
parameter the logs cannot identify is held at its prior (the plant file's value) and its
prior uncertainty is either carried into the other intervals or the intervals say plainly that
they are conditional. Four logs of the bundled set keep this quick (one compilation)."""

import copy
import json

import numpy as np
import pytest

from hydroarc_jax import jsonfiles, plant_files
from hydroarc_jax.errors import InputError
from identification import IdentifyConfig, identify, load_logs, predict, segment_logs


@pytest.fixture(scope="module")
def logs():
    keep = ("ext_v040p00mmps", "ret_v040p00mmps", "ext_v150p00mmps", "ret_v150p00mmps")
    return [lg for lg in load_logs([jsonfiles.data_path("logs")]) if lg.name in keep]


def _slipped(logs, change):
    out = []
    for lg in logs:
        c = copy.copy(lg)
        c.metadata = dict(lg.metadata)
        change(c)
        out.append(c)
    return out


SLIPS = {
    # pressures logged in bar under a plain (SI) column name
    "pressures in bar": lambda c: (setattr(c, "p1", c.p1 / 1e5), setattr(c, "p2", c.p2 / 1e5)),
    # positions logged in mm under a plain column name
    "positions in mm": lambda c: setattr(c, "x", c.x * 1e3),
    # positions in cm declared as mm: inside the stroke, so no range check can see it
    "positions 10x too small": lambda c: setattr(c, "x", c.x * 0.1),
    # a wrong payload in the metadata (within the arm's range, 40 x the real one)
    "payload 400 kg": lambda c: c.metadata.__setitem__("payload_kg", 400.0),
}


def test_an_impossible_payload_is_refused_before_any_fit(logs):
    with pytest.raises(InputError, match="payload_kg"):
        identify(_slipped(logs, lambda c: c.metadata.__setitem__("payload_kg", 1e6)))


@pytest.mark.parametrize("slip", list(SLIPS))
def test_unit_slips_that_pass_the_loader_are_not_ok(logs, slip):
    res = identify(_slipped(logs, SLIPS[slip]), IdentifyConfig(max_iter=8))
    assert res.status == "failed", (slip, res.reasons)
    assert res.reasons and all(r.split(":")[0] in ("failed", "warning") for r in res.reasons)
    assert any(r.startswith("failed") for r in res.reasons)


def test_failed_verdict_is_saved_and_reported(logs, tmp_path):
    res = identify(_slipped(logs, SLIPS["pressures in bar"]), IdentifyConfig(max_iter=8))
    res.save(tmp_path / "params.json")
    doc = json.loads((tmp_path / "params.json").read_text())
    assert doc["status"] == "failed" and doc["reasons"] == res.reasons
    assert doc["fit"]["verdict"]["status"] == "failed"
    assert any("units" in r for r in doc["reasons"])
    plant_files.load_params(tmp_path / "params.json")  # still a loadable parameter file
    text = res.write_report(tmp_path / "report").read_text()
    assert "## Verdict: failed" in text and "do not use these parameters" in text


@pytest.fixture(scope="module")
def fast_only(logs):
    """Runs at 0.04 and 0.15 m/s: nothing slow enough to feel the Stribeck term."""
    return identify(logs)


def test_clean_logs_are_ok_and_the_unidentifiable_is_held_at_its_prior(fast_only):
    res = fast_only
    assert res.status in ("ok", "warning"), res.reasons
    assert not any(r.startswith("failed") for r in res.reasons)
    default = plant_files.load_params()
    assert "vs" in res.held
    for n, h in res.held.items():
        # At the plant file's value with a stated std, never at 0 or at a static-stage guess.
        assert h["value"] == getattr(default, n) == getattr(res.params, n), n
        assert h["prior_std"] > 0 and h["propagated"] and "prior" in h["source"]
        assert n not in res.std_errors and n not in res.intervals
    assert res.conditional_on == []
    contrib = res.fit["dynamic"]["std_error_variants"]["held_contribution"]
    assert contrib["Fs"] > 0  # the held vs moves the fitted Fs: its interval carries that


def test_held_prior_from_the_init_file_and_conditional_intervals(logs, fast_only, tmp_path):
    init = tmp_path / "init.json"
    plant_files.save_params(init, plant_files.load_params(), std_errors={"vs": 0.001})
    res = identify(logs, IdentifyConfig(propagate_held=False), init=init)
    assert res.held["vs"]["prior_std"] == 0.001 and res.held["vs"]["source"] == "std_errors of the init file"
    assert res.conditional_on == sorted(res.held)
    assert any("conditional" in r for r in res.reasons) and res.status != "ok"
    # Conditional intervals are narrower than the propagated ones (same fit otherwise).
    for n in ("Fs", "Fc"):
        w_cond = np.diff(res.intervals[n])[0]
        w_prop = np.diff(fast_only.intervals[n])[0]
        assert w_cond < w_prop, n
    doc_path = tmp_path / "p.json"
    res.save(doc_path)
    doc = json.loads(doc_path.read_text())
    assert doc["conditional_on"] == res.conditional_on and "vs" in doc["held"]


def test_config_object_equals_the_keywords_and_predict_is_public(logs, fast_only):
    cfg = IdentifyConfig(max_iter=40)
    with pytest.raises(TypeError, match="no_such_option"):
        identify(logs, cfg, no_such_option=1)  # options are the config's fields, not keywords
    with pytest.raises(Exception, match="valid names"):
        IdentifyConfig(fix={"nope": 1.0})
    assert hash(IdentifyConfig(fix={"vs": 0.01})) == hash(IdentifyConfig(fix=["vs=0.01"]))
    segs = segment_logs(fast_only.logs, fast_only.params)
    sim = predict(fast_only.params, segs, logs[0].Ts)
    assert sim.shape == segs.meas.shape and np.all(np.isfinite(sim))
    # From the measured starts (no fitted corrections) the identified plant tracks the log to
    # about the noise level of the starting state.
    err = (sim - segs.meas)[segs.mask.astype(bool)]
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 1e-3
