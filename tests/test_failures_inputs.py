"""Issue 12, bad input: every case is an InputError before any work -> exit 2 with the file,
line and field named, no traceback, nothing written (README "Exit codes and failure
guarantees"). Most checks run without a rollout; the few CLI runs use 20 ms simulations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cli_harness import check_guarantees
from hydroarc_jax import gains_files, input_limits, plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.jsonfiles import data_path
from hydroarc_jax.params import NUMERIC_FIELDS


def _params_doc():
    return json.loads(data_path("plant_params.json").read_text())


def _gains_doc():
    return json.loads(data_path("gains_arc_paper.json").read_text())


def _write_params(tmp_path, name="p.json", **changes):
    doc = _params_doc()
    doc["params"].update(changes)
    path = tmp_path / name
    path.write_text(json.dumps(doc, indent=1))
    return path


def _error(fn, *a, **kw) -> InputError:
    with pytest.raises(InputError) as e:
        fn(*a, **kw)
    return e.value


# -- JSON structure ------------------------------------------------------------------------

def test_duplicate_keys_are_refused_with_line_and_field(tmp_path):
    text = json.dumps(_gains_doc(), indent=1).replace('"kp": 19.0', '"kp": 19,\n  "kp": 1e6')
    assert text.count('"kp"') == 2
    path = tmp_path / "dup.json"
    path.write_text(text)
    e = _error(gains_files.load_gains, path)
    line = text.splitlines().index('  "kp": 1e6,') + 1
    assert e.path == path and e.field == "gains.kp" and e.line == line
    assert "duplicate key 'kp'" in str(e)


@pytest.mark.parametrize("digits", [400, 5000])
def test_huge_integers_are_refused_with_line_and_field(tmp_path, digits):
    text = json.dumps(_params_doc(), indent=1).replace('"A1": 0.002027', '"A1": ' + "9" * digits)
    path = tmp_path / "big.json"
    path.write_text(text)
    e = _error(plant_files.load_params, path)
    assert e.field == "params.A1" and e.line == next(
        i for i, ln in enumerate(text.splitlines(), 1) if '"A1"' in ln)
    assert f"{digits} digits" in str(e)


def test_float_overflow_is_named(tmp_path):
    path = _write_params(tmp_path)
    path.write_text(path.read_text().replace('"Ps": 6900000.0', '"Ps": 1e400'))
    e = _error(plant_files.load_params, path)
    assert e.field == "params.Ps" and "overflows a float64" in str(e)


def test_deep_nesting_and_binary_bytes_are_input_errors(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    e = _error(plant_files.load_params, deep)
    assert "nested deeper than 64" in str(e) and e.line == 1
    binary = tmp_path / "bin.json"
    binary.write_bytes(b'{"params":\n {"a": \xff\xfe\x00}}')
    e = _error(plant_files.load_params, binary)
    assert "not UTF-8" in str(e) and e.line == 2
    folder = tmp_path / "dir.json"
    folder.mkdir()
    assert "is a folder" in str(_error(plant_files.load_params, folder))
    big = tmp_path / "huge.json"
    with open(big, "wb") as f:
        f.truncate(input_limits.MAX_JSON_BYTES + 10)
    assert "larger than" in str(_error(plant_files.load_params, big))


def test_python_api_rejects_integers_that_overflow():
    values = {**plant_files.load_params()._asdict(), "J0": 10**400}
    assert _error(plant_files.params_from_dict, values).field == "J0"


# -- physical sanity -------------------------------------------------------------------------

@pytest.mark.parametrize("changes, field, needle", [
    ({"Ps": 1e308}, "Ps", "supply pressure"),          # used to be blamed on kq1
    ({"kq1": 5e-324}, "kq1", "flow gain"),             # divided by zero in the export
    ({"L0": 5.0}, "L0", "impossible geometry"),         # "please report this as a bug"
    ({"stroke": 0.5}, "stroke", "impossible geometry"),  # the arm folds flat mid-stroke
    ({"a": 0.1, "b": 0.1}, "L0", "impossible geometry"),
    ({"payload_kg": 1e6}, "payload_kg", "rating"),
    ({"valve_offset": 20.0}, "valve_offset", "u_max"),
])
def test_implausible_plants_are_blamed_on_the_right_field(tmp_path, changes, field, needle):
    e = _error(plant_files.load_params, _write_params(tmp_path, **changes))
    assert e.field == field and needle in str(e), str(e)


def test_every_plant_limit_has_a_reason_and_the_bundled_plant_is_inside():
    p = plant_files.load_params()
    for name, (lo, hi, reason) in input_limits.PLANT_RANGES.items():
        assert lo <= getattr(p, name) <= hi and reason, name
    assert set(input_limits.PLANT_RANGES) == set(NUMERIC_FIELDS)  # every field but the axis


def test_reference_filter_bandwidth_is_bounded(tmp_path):
    doc = _gains_doc()
    doc["gains"]["wf"] = 1e300
    path = tmp_path / "g.json"
    path.write_text(json.dumps(doc))
    e = _error(gains_files.load_gains, path)
    assert e.field == "wf" and "bandwidth" in str(e)


# -- the CLI: exit 2, the file/line/field in the message, nothing written -----------------------

def _params_cases(tmp_path):
    yield _write_params(tmp_path, "wf_geom.json", L0=5.0), "'L0'"
    yield _write_params(tmp_path, "ps.json", Ps=1e308), "'Ps'"
    yield _write_params(tmp_path, "kq.json", kq1=5e-324), "'kq1'"
    big = tmp_path / "big.json"
    big.write_text('{"params": {"a": ' + "9" * 5000 + "}}")
    yield big, "line 1"
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    yield deep, "nested"
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\xff\xfe\x00\x01garbage\x80")
    yield binary, "not UTF-8"


def test_cli_bad_params_files_exit_2_naming_the_file(tmp_path):
    root = tmp_path
    for path, needle in list(_params_cases(tmp_path)):
        for argv in (["simulate", "--params", path, "--duration", "0.02", "--out", root / "o"],
                     ["export", data_path("gains_arc_paper.json"), "--force", "--format", "json",
                      "--params", path, "--out", root / "e.json"],
                     ["sweep", "--grid", "kp=5:10:2", "--params", path, "--out", root / "w"]):
            rc, _, err = check_guarantees(argv, root, inputs=[path])
            assert rc == 2 and str(path) in err and needle in err, (argv, err)


def test_cli_bad_gains_exit_2(tmp_path):
    doc = _gains_doc()
    doc["gains"]["wf"] = 1e300
    g = tmp_path / "wf.json"
    g.write_text(json.dumps(doc))
    dup = tmp_path / "dup.json"
    dup.write_text(json.dumps(_gains_doc()).replace('"kp": 19.0', '"kp": 19, "kp": 1e6'))
    for path, needle in ((g, "'wf'"), (dup, "duplicate key 'kp'")):
        for argv in (["simulate", "--gains", path, "--duration", "0.02", "--out", tmp_path / "o"],
                     ["export", path, "--force", "--format", "toml"]):
            rc, _, err = check_guarantees(argv, tmp_path, inputs=[path])
            assert rc == 2 and str(path) in err and needle in err, err


@pytest.mark.parametrize("flags, field", [
    (["--duration", "1e-4"], "--duration"),     # an empty scan: IndexError before
    (["--duration", "inf"], "--duration"),
    (["--duration", "1e9"], "--duration"),
    (["--seed", "9223372036854775808"], "--seed"),  # OverflowError before
    (["--seed", "-1"], "--seed"),
    (["--payload-kg", "1e6", "--allow-payload-outside"], "--payload-kg"),
])
def test_cli_flag_limits_exit_2(tmp_path, flags, field):
    for cmd in (["simulate"], ["compare"]) if "--payload-kg" not in flags else (["simulate"],):
        rc, _, err = check_guarantees(cmd + flags + ["--out", tmp_path / "o"], tmp_path)
        assert rc == 2 and field in err, err


@pytest.mark.parametrize("argv, field", [
    (["tune", "--horizon-s", "1e-4"], "--horizon-s"),
    (["tune", "--seeds", "100000"], "--seeds"),
    (["tune", "--heldout-duration", "inf"], "--heldout-duration"),
    (["pipeline", "--horizon-s", "1e-4"], "--horizon-s"),
    (["sweep", "--grid", "kp=1:2:1000000000"], "--grid"),   # numpy allocated it first
    (["sweep", "--grid", "kp=1:2:1000", "--grid", "k2s=1:2:1000"], "--grid"),
    (["sweep", "--grid", "kp=1:2:2", "--chunk-size", "100000000"], "--chunk-size"),
    (["synth-logs", "--seed", "4294967296"], "--seed"),
    (["synth-logs", "--payload", "1e9"], "--payload"),
])
def test_other_commands_check_limits_up_front(tmp_path, argv, field):
    rc, _, err = check_guarantees(argv + ["--out", tmp_path / "o"], tmp_path)
    assert rc == 2 and field in err, err


def test_export_control_period_and_tiny_flow_gain_exit_2(tmp_path):
    gains = data_path("gains_arc_paper.json")
    rc, _, err = check_guarantees(["export", gains, "--force", "--format", "json", "--ts",
                                   "1e300"], tmp_path)
    assert rc == 2 and "--ts" in err
    doc = _gains_doc()
    doc["Ts_s"] = 1e300
    g = tmp_path / "g.json"
    g.write_text(json.dumps(doc))
    rc, _, err = check_guarantees(["export", g, "--force", "--format", "c-header"], tmp_path,
                                  inputs=[g])
    assert rc == 2 and str(g) in err and "'Ts_s'" in err
    kq = _write_params(tmp_path, "kq.json", kq1=5e-324)
    rc, _, err = check_guarantees(["export", gains, "--force", "--format", "csv", "--params", kq,
                                   "--out", tmp_path / "x.csv"], tmp_path)
    assert rc == 2 and "'kq1'" in err and "ZeroDivision" not in err


def test_long_comment_line_in_a_log_is_no_traceback(tmp_path):
    """A comment over 131072 characters used to raise _csv.Error (exit 1, traceback)."""
    logs = tmp_path / "logs"
    logs.mkdir()
    for src in sorted(data_path("logs").glob("*.csv"))[:4]:
        (logs / src.name).write_text(src.read_text())
    first = sorted(logs.glob("*.csv"))[0]
    first.write_text("# " + "x" * 140_000 + "\n" + first.read_text())
    rc, _, err = check_guarantees(["identify", logs, "--static-only", "--quiet", "--out",
                                   tmp_path / "p.json"], tmp_path, inputs=[first])
    assert rc in (0, 2) and "_csv.Error" not in err, err


def test_simulate_uses_the_payload_of_the_params_file(tmp_path):
    """payload_kg inside a parameter file was ignored (the flag's default 0 won silently)."""
    path = _write_params(tmp_path, payload_kg=30.0)
    rc, _, err = check_guarantees(["simulate", "--params", path, "--duration", "0.02", "--out",
                                   tmp_path / "a"], tmp_path, inputs=[path])
    assert rc == 0 and json.loads((tmp_path / "a" / "summary.json").read_text())["payload_kg"] == 30
    rc, _, err = check_guarantees(["simulate", "--params", path, "--payload-kg", "10",
                                   "--duration", "0.02", "--out", tmp_path / "b"], tmp_path)
    assert rc == 0 and "replaces payload_kg = 30 kg" in err
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["payload_kg"] == 10
    out_of_rating = _write_params(tmp_path, "heavy.json", payload_kg=60.0)
    rc, _, err = check_guarantees(["simulate", "--params", out_of_rating, "--duration", "0.02",
                                   "--out", tmp_path / "c"], tmp_path)
    assert rc == 2 and str(out_of_rating) in err and "'payload_kg'" in err


# -- tuning checkpoints ------------------------------------------------------------------------

def _bowl(theta, lam, mu):
    theta = np.asarray(theta)
    f = float(np.sum((theta - 3.0) ** 2))
    return f, {"f": f}, 2.0 * (theta - 3.0)


def _checkpoint(tmp_path):
    from tuning.tune import Checkpointer, adam_search

    path = tmp_path / "checkpoint.json"
    ck = Checkpointer(path, "fp", {"s": 1})
    adam_search(_bowl, np.zeros(2), lambda t: t, 4, checkpoint=ck, checkpoint_every=2)
    return path


def _resume(path):
    from tuning.tune import Checkpointer, adam_search

    ck = Checkpointer(path, "fp", {"s": 1}, resume=True)
    return adam_search(_bowl, np.zeros(2), lambda t: t, 6, checkpoint=ck, checkpoint_every=2)


def test_checkpoint_problems_name_the_file_and_field(tmp_path):
    path = _checkpoint(tmp_path)
    good = path.read_text()
    assert _resume(path).best_loss < 18.0  # a sound checkpoint resumes
    path.write_text(good[: len(good) // 2])  # truncated (a full disk, a killed copy)
    e = _error(_resume, path)
    assert e.path == path and e.line is not None and "not valid JSON" in str(e)
    doc = json.loads(good)
    del doc["fingerprint"]  # was a KeyError
    path.write_text(json.dumps(doc))
    e = _error(_resume, path)
    assert e.path == path and e.field == "fingerprint"
    doc = json.loads(good)
    doc["adam"]["theta"] = [float("nan"), 1.0]  # resumed without complaint before
    path.write_text(json.dumps(doc))
    e = _error(_resume, path)
    assert e.path == path and e.field == "adam.theta" and "finite" in str(e)
    doc = json.loads(good)
    doc["adam"]["iteration"] = -10**30  # ran "forever" (found by benchmarks/fuzz_long.py)
    path.write_text(json.dumps(doc))
    assert _error(_resume, path).field == "adam.iteration"
    doc = json.loads(good)
    del doc["adam"]["opt_state"]
    path.write_text(json.dumps(doc))
    e = _error(_resume, path)
    assert e.field == "adam" and "opt_state" in str(e)


def test_limits_module_documents_every_bound():
    assert input_limits.MIN_DURATION_S == 0.01 and math.isfinite(input_limits.MAX_DURATION_S)
    assert input_limits.SEED_RANGE == (0, 2**32 - 1)
    for name in ("MAX_JSON_BYTES", "MAX_JSON_DEPTH", "MAX_JSON_INT_DIGITS", "MAX_GRID_POINTS",
                 "MAX_SWEEP_ROLLOUTS", "MAX_CHUNK_SIZE", "MAX_SEEDS"):
        assert getattr(input_limits, name) > 0


def test_a_nul_in_an_input_file_name_is_exit_2(tmp_path):
    bad = "a\x00b.json"
    for argv in (["simulate", "--params", bad, "--out", tmp_path / "o"],
                 ["export", data_path("gains_arc_paper.json"), "--force", "--format", "json",
                  "--params", bad, "--out", tmp_path / "x.json"],
                 ["identify", bad, "--static-only", "--out", tmp_path / "p.json"],
                 ["tune", "--init", bad, "--out", tmp_path / "t"]):
        rc, _, err = check_guarantees(argv, tmp_path)
        assert rc == 2 and "NUL character" in err, (argv, err)


# -- one validation of every input: versions, controllers, list flags, contradictions ----------

def test_the_acceptance_spec_has_the_cli_payload_limits(tmp_path):
    from tuning.acceptance import AcceptanceSpec

    doc = json.loads(data_path("acceptance.json").read_text())
    for payloads, needle in (([0, 4000], "outside 0..450 kg"), ([0, 0, 45], "given 2 times")):
        doc["scenarios"]["payloads_kg"] = payloads
        path = tmp_path / "spec.json"
        path.write_text(json.dumps(doc))
        e = _error(AcceptanceSpec.load, path)
        assert e.field == "scenarios.payloads_kg" and needle in str(e) and e.path == path


@pytest.mark.parametrize("kind", ["params", "gains"])
def test_files_of_a_newer_version_or_another_format_are_refused(tmp_path, kind):
    load = plant_files.load_params if kind == "params" else gains_files.load_gains
    doc = _params_doc() if kind == "params" else _gains_doc()
    path = tmp_path / f"{kind}.json"
    for version, needle in ((99, "version 99"), ("2", "expected a version number"),
                            (True, "expected a version number")):
        path.write_text(json.dumps({**doc, "version": version}))
        e = _error(load, path)
        assert e.field == "version" and needle in str(e), str(e)
    path.write_text(json.dumps({**doc, "format": "hydroarc.acceptance"}))
    assert _error(load, path).field == "format"


def test_gains_without_a_controller_are_refused_and_another_controller_is_noted(tmp_path):
    doc = _gains_doc()
    del doc["controller"]
    path = tmp_path / "g.json"
    path.write_text(json.dumps(doc))
    e = _error(gains_files.load_gains, path)
    assert e.field == "controller" and "missing" in str(e)
    path.write_text(json.dumps(_gains_doc()))  # arc1 gains
    note = gains_files.controller_note(path, "arc2")
    assert "'arc1'" in note and "'arc2'" in note
    assert gains_files.controller_note(path, "arc1") is None
    # the CLI says it (stopped before the tuning: a missing --reference)
    rc, _, err = check_guarantees(["tune", "--controller", "arc2", "--init", path,
                                   "--reference", tmp_path / "missing.json",
                                   "--out", tmp_path / "t"], tmp_path, inputs=[path])
    assert rc == 2 and "note: --init" in err and "run as 'arc2'" in err


@pytest.mark.parametrize("argv, needle", [
    (["tune", "--payloads-kg", "0,,45"], "empty item"),
    (["tune", "--payloads-kg", "0,45,"], "empty item"),
    (["tune", "--payloads-kg", "0,0,0,45"], "given 3 times"),
    (["tune", "--payloads-kg", "0,0.0"], "given 2 times"),
    (["tune", "--heldout-payloads-kg", "7.5,7.5"], "given 2 times"),
    (["tune", "--experiments", "fast-p2p,fast-p2p"], "given 2 times"),
    (["tune", "--tune", "kp,,k2s"], "empty item"),
    (["tune", "--bounds", "kp=1:40,kp=2:30"], "given twice"),
    (["tune", "--pareto", "chatter=0.8,0.8"], "given 2 times"),
    (["sweep", "--grid", "kp=5:10:2", "--payloads-kg", "0,0"], "given 2 times"),
    (["sweep", "--grid", "kp=5:10:2", "--experiments", "sine,,fast-p2p"], "empty item"),
    (["compare", "--controllers", "arc1,arc1"], "given 2 times"),
    (["identify", "LOGS", "--fit-valve", "--no-fit-valve"], "contradicts --fit-valve"),
    (["tune", "--devices", "100000"], "--devices"),
    (["simulate", "--duration", "0.02", "--out", "/"], "system folder /"),
    (["simulate", "--duration", "0.02", "--out", "/etc/hydroarc"], "system folder"),
    (["export", "GAINS", "--force", "--format", "json", "--out", "/usr/gains.json"],
     "system folder /usr"),
])
def test_list_flags_contradictions_devices_and_system_folders_exit_2(tmp_path, argv, needle):
    gains = tmp_path / "g.json"
    gains.write_text(json.dumps(_gains_doc()))
    argv = [{"LOGS": data_path("logs"), "GAINS": gains}.get(a, a) for a in argv]
    if "--out" not in argv:
        argv += ["--out", tmp_path / "out"]
    rc, _, err = check_guarantees(argv, tmp_path, inputs=[gains])
    assert rc == 2 and needle in err, err
