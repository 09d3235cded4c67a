"""hydroarc replay: a logged closed-loop run re-simulated with the plant and gains. With the
plant that made the log the free run fits it closely; with a wrong bulk modulus (x0.5) the
pressures and the command fit measurably worse."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hydroarc_jax import gains_files, plant_files
from hydroarc_jax.params import SensorParams
from hydroarc_jax.simulate import simulate
from hydroarc.replay import nrmse_pct, replay
from hydroarc.synth_logs import default_truth
from identification.logs import Log, log_to_csv

ROOT = Path(__file__).resolve().parent.parent


def _logged(controller, noise, gains=None, seed=3):
    """A slow point-to-point move on a plant with other truths than the bundled one (flow
    gains, bulk modulus, friction, 10 kg), logged with or without the spec's sensor noise
    (the loop itself runs with it either way when ``noise``)."""
    truth = default_truth()._replace(payload_kg=10.0)
    sp = SensorParams() if noise else SensorParams.ideal()
    res = simulate(controller, "slow-p2p", 10.0, params=truth, gains=gains, seed=seed,
                   duration=2.0, sensor_params=sp)
    s = res.series
    rng = np.random.default_rng(11)
    n = s["t"].size
    k = 1.0 if noise else 0.0
    log = Log.from_arrays(s["t"], s["x"] + k * 3e-4 * rng.standard_normal(n),
                          s["p1"] + k * 3e4 * rng.standard_normal(n),
                          s["p2"] + k * 3e4 * rng.standard_normal(n), s["u_V"], xd=s["xLd"],
                          metadata={"payload_kg": 10.0}, name="closed_loop.csv", params=truth)
    return truth, log


@pytest.fixture(scope="module")
def run():
    return _logged("arc1", noise=False)


def test_replay_with_the_true_plant_fits_and_a_wrong_one_does_not(run):
    """Exact logs: the replay is the run again (start state from local fits, the reference
    filter initialised as on the machine); beta_e x0.5 changes pressures and command."""
    truth, log = run
    gains = gains_files.load_gains(None, "arc1")[1]
    good = replay(log, truth, gains, "arc1")
    bad = replay(log, truth._replace(beta_e=0.5 * truth.beta_e), gains, "arc1")
    assert not good.diverged and not bad.diverged
    for c in ("x", "p1", "p2", "u"):
        assert good.nrmse_pct[c] < 1.0, good.nrmse_pct
    for c in ("p1", "p2", "u"):
        assert bad.nrmse_pct[c] > max(5.0, 5 * good.nrmse_pct[c]), (c, good.nrmse_pct, bad.nrmse_pct)
    assert "NRMSE" in str(good)


@pytest.mark.slow
def test_replay_of_a_noisy_pid_run():
    """With sensor noise in the loop and in the log the position still fits to the noise
    floor; the wrong bulk modulus is worse on every channel."""
    truth, log = _logged("pid", noise=True)
    gains = gains_files.load_gains(None, "pid")[1]
    good = replay(log, truth, gains, "pid")
    bad = replay(log, truth._replace(beta_e=0.5 * truth.beta_e), gains, "pid")
    assert good.nrmse_pct["x"] < 1.0
    for c in ("x", "p1", "p2", "u"):
        assert bad.nrmse_pct[c] > 3 * good.nrmse_pct[c], (c, good.nrmse_pct, bad.nrmse_pct)


def test_nrmse_definition():
    meas = np.array([0.0, 1.0, 2.0, 3.0])
    sim = meas + np.array([0.1, -0.1, 0.1, -0.1])
    pct, rms = nrmse_pct(sim, meas)
    assert rms == pytest.approx(0.1) and pct == pytest.approx(100 * 0.1 / np.std(meas))
    assert nrmse_pct(sim, np.ones(4))[0] == float("inf")


@pytest.mark.slow
def test_replay_cli_writes_json_and_figures(run, tmp_path):
    truth, log = run
    plant_files.save_params(tmp_path / "truth.json", truth)
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "closed_loop.csv").write_text(
        log_to_csv(log, columns=("t", "x", "xd", "p1", "p2", "u")))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "hydroarc.cli", "replay", str(tmp_path / "logs"),
                        "--params", str(tmp_path / "truth.json"), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "replay.json").read_text())
    rec = doc["replays"][0]
    assert rec["log"] == "closed_loop" and rec["nrmse_pct"]["x"] < 1.0
    assert (out / "replay_closed_loop.png").stat().st_size > 10_000


def test_replay_cli_refuses_a_log_without_the_desired_position(tmp_path):
    """Named file and column, exit 2, nothing written (checked before any simulation)."""
    rng = np.random.default_rng(0)
    t = np.arange(500) * 1e-3
    log = Log.from_arrays(t, 0.05 + 0.01 * t + 1e-4 * rng.standard_normal(500),
                          1.5e6 + 1e4 * rng.standard_normal(500), 2.8e6 + 1e4 * rng.standard_normal(500),
                          0.5 + 0.1 * rng.standard_normal(500), name="run.csv")
    (tmp_path / "open").mkdir()
    (tmp_path / "open" / "run.csv").write_text(log_to_csv(log))
    r = subprocess.run([sys.executable, "-m", "hydroarc.cli", "replay", str(tmp_path / "open"),
                        "--out", str(tmp_path / "out2")], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 2 and "xd" in r.stderr and "run.csv" in r.stderr
    assert not (tmp_path / "out2").exists()
