"""Issue 12, divergence: a non-finite valve command (or state) is a divergence with its step and
cause, the files are written and say so, and the CLI exits 1 (simulate, sweep, tune)."""

from __future__ import annotations

import json
from types import SimpleNamespace

from cli_harness import check_guarantees
from hydroarc import outputs
from hydroarc_jax.jsonfiles import data_path


def test_simulate_with_a_nan_command_diverges_and_exits_1(tmp_path):
    """kp = 1e300 gave a NaN command that was replaced by 0 V: exit 0, diverged false."""
    doc = json.loads(data_path("gains_arc_paper.json").read_text())
    doc["gains"]["kp"] = 1e300
    g = tmp_path / "g.json"
    g.write_text(json.dumps(doc))
    out = tmp_path / "o"
    rc, _, err = check_guarantees(["simulate", "--gains", g, "--duration", "0.02", "--out", out],
                                  tmp_path, inputs=[g])
    assert rc == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["diverged"] is True and s["diverged_step"] >= 0
    assert s["diverged_cause_text"] == "non-finite valve command"
    assert f"diverged at step {s['diverged_step']}" in err and "non-finite valve command" in err
    assert {p.name for p in out.iterdir()} >= {"summary.json", "rollout.csv", "tracking.png",
                                               outputs.MANIFEST_NAME}


def test_sweep_reports_divergence_causes_and_removes_stale_heatmaps(tmp_path):
    out = tmp_path / "w"
    base = ["sweep", "--payloads-kg", "0", "--experiments", "fast-p2p", "--duration", "0.02",
            "--grid", "kp=1e299:1e300:2"]
    rc, so, err = check_guarantees(base + ["--grid", "k2s=5:10:2", "--out", out], tmp_path)
    assert rc == 1, err  # every point diverged
    assert "every grid point diverged" in err and "non-finite valve command: 4" in err
    assert (out / "sweep.csv").is_file() and (out / "heatmap_kp_k2s.png").is_file()
    rc, so, err = check_guarantees(base + ["--grid", "k3s=5:10:2", "--out", out], tmp_path)
    assert rc == 1 and (out / "heatmap_kp_k3s.png").is_file()
    assert not (out / "heatmap_kp_k2s.png").exists()  # the earlier grid's figure is gone
    assert "removed stale" in err


def test_tune_exits_1_when_a_held_out_rollout_diverged(capsys):
    ok = SimpleNamespace(acceptance={"criteria": [{"kind": "diverged", "passed": True}]})
    assert outputs.diverged_exit("hydroarc tune", ok, "out") == 0
    assert outputs.diverged_exit("hydroarc tune", None, "out") == 0
    bad = SimpleNamespace(acceptance={"criteria": [
        {"kind": "tracking", "passed": False},
        {"kind": "diverged", "passed": False, "detail": {"diverged": [
            {"cause_text": "non-finite valve command", "step": 17, "seed": 1000,
             "perturbation": "valve_hz x0.7"}]}}]})
    assert outputs.diverged_exit("hydroarc tune", bad, "out") == 1
    err = capsys.readouterr().err
    assert "1 held-out validation rollout(s) diverged" in err and "step 17" in err
    assert "non-finite valve command" in err and "out" in err
