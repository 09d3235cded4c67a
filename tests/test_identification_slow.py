"""Slower identification checks (deselect with -m 'not slow')."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import fsolve

from hydroarc_jax import jsonfiles, plant, plant_files
from hydroarc_jax.geometry import kinematics
from hydroarc.synth_logs import default_truth
from identification import IdentifyConfig, Log, identify

pytestmark = pytest.mark.slow


def _equilibrium(u, x0, p):
    """Steady (v, p1, p2) for a constant valve command: flows match the rod, forces balance."""
    _, dq, d2q = kinematics(jnp.asarray(x0), p)
    c = float((p.J0 + p.J1) * dq * d2q)

    def s(dp):
        return dp / (dp * dp + p.dp_laminar**2) ** 0.25

    def f(z):
        v, p1, p2 = z[0], z[1] * 1e6, z[2] * 1e6
        F = (p.Fc + (p.Fs - p.Fc) * np.exp(-((v / p.vs) ** 2))) * np.tanh(v / p.eps_v) + p.b_v * v
        if u >= 0:
            q1, q2 = p.kq1 * u * s(p.Ps - p1), p.kq2 * u * s(p2)
        else:
            q1, q2 = p.kq1 * u * s(p1), p.kq2 * u * s(p.Ps - p2)
        return [(q1 - p.A1 * v) * 1e4, (q2 - p.A2 * v) * 1e4, (p1 * p.A1 - p2 * p.A2 - F - c * v * v) / 1e3]

    z = fsolve(f, [0.045 * u, 1.0, 2.0], xtol=1e-13)
    return z[0], z[1] * 1e6, z[2] * 1e6


def test_logs_without_transients_cannot_identify_beta_e():
    """Open-loop runs at constant valve commands, started at their equilibrium: the pressures
    never move, so the bulk modulus has nothing to act on. The fit must say so and hold it,
    while the flow gains still come out right. (The truth's Stribeck part is the
    initial one: no run is slow enough to identify it, and a held, wrong Stribeck velocity
    would leave a friction mismatch that a free bulk modulus partly absorbs.)"""
    truth = default_truth()._replace(Fs=300.0, vs=0.01)
    n = 1400
    rng = np.random.default_rng(0)

    @jax.jit
    def run(s0, u):
        def body(st, _):
            return plant.step(st, u, 1e-3, truth), st
        return jax.lax.scan(body, s0, None, length=n)[1]

    logs = []
    for u in (0.5, 1.5, 3.0, -0.5, -1.5, -3.0):
        x0 = 0.04 if u > 0 else 0.26
        v, p1, p2 = _equilibrium(u, x0, truth)
        st = np.asarray(run(jnp.array([x0, v, p1, p2, u, 0.0]), u))
        t = np.arange(n) * 1e-3
        logs.append(Log(f"const_u{u:+.1f}.csv", t, st[:, 0] + 3e-4 * rng.standard_normal(n),
                        st[:, 2] + 3e4 * rng.standard_normal(n), st[:, 3] + 3e4 * rng.standard_normal(n),
                        np.full(n, u), metadata={"payload_kg": truth.payload_kg}))
    res = identify(logs)
    assert any(w.startswith("beta_e cannot be identified") for w in res.warnings), res.warnings
    assert "beta_e" in res.fit["dynamic"]["not_identified"]
    assert "beta_e" not in res.std_errors
    assert res.params.beta_e == plant_files.load_params().beta_e  # held at the initial value
    for name in ("kq1", "kq2"):  # the steady flow balance still gives the flow gains
        assert getattr(res.params, name) == pytest.approx(getattr(truth, name), rel=0.01)
    assert np.isfinite(list(res.std_errors.values())).all()


def test_valve_bandwidth_and_offset_options():
    res = identify([jsonfiles.data_path("logs")],
                   IdentifyConfig(fit_valve=True, fit_offset=True, max_iter=60))
    truth = plant_files.load_params(jsonfiles.data_path("logs") / "truth.json")
    assert res.fit["dynamic"]["status"] == "ok"
    assert res.params.valve_hz == pytest.approx(truth.valve_hz, rel=0.02)
    assert abs(res.params.valve_offset) < 0.01
    assert res.params.beta_e == pytest.approx(truth.beta_e, rel=0.05)


def test_normal_operation_logs_identify_with_honest_intervals(tmp_path):
    """The closed-loop ARC runs of the paper's experiments (``hydroarc simulate``'s
    rollout.csv, fast-p2p and sine at 0 kg) as identification logs: the command column is
    ``u_V``, the position never holds a speed long, the static stage's friction line is
    absurd there (it is not used as a start), and the dynamic stage still identifies
    everything, with intervals that hold the truth. rollout.csv holds the true states, so the
    spec's sensor noise is added to them here."""
    from hydroarc.cli import main
    from identification import load_logs

    truth = default_truth()._replace(payload_kg=0.0)
    plant_files.save_params(tmp_path / "truth.json", truth)
    files = []
    for exp in ("fast-p2p", "sine"):
        assert main(["simulate", "--experiment", exp, "--params", str(tmp_path / "truth.json"),
                     "--out", str(tmp_path / exp)]) == 0
        files.append(tmp_path / exp / "rollout.csv")
    rng = np.random.default_rng(1)
    logs = load_logs(files, plant_files.load_params(), {"u_V": "u"})
    for lg in logs:
        lg.x = lg.x + 3e-4 * rng.standard_normal(len(lg))
        lg.p1 = lg.p1 + 3e4 * rng.standard_normal(len(lg))
        lg.p2 = lg.p2 + 3e4 * rng.standard_normal(len(lg))
    res = identify(logs)
    assert res.status != "failed", res.reasons
    tol = {"kq1": 0.01, "kq2": 0.01, "beta_e": 0.05, "Fc": 0.10, "Fs": 0.10, "b_v": 0.10}
    for name, t in tol.items():
        assert getattr(res.params, name) == pytest.approx(getattr(truth, name), rel=t), name
    for name in ("kq1", "kq2", "beta_e", "Fc", "b_v", "valve_hz"):
        lo, hi = res.intervals[name]
        assert lo <= getattr(truth, name) <= hi, name
    # Nothing is held at 0: a held parameter sits at the plant file's value with its std.
    for n, h in res.held.items():
        assert h["value"] == getattr(plant_files.load_params(), n) and h["prior_std"] > 0


def test_mismatched_logs_short():
    """One seed of the mismatch benchmark, shortened (three speeds, 0.8 s holds): a
    second-order valve, one sample of sensor delay, quantised position and a cross-port
    leakage. The structure search finds the valve order and the delay, the verdict is not
    failed, and the flow-gain and bulk-modulus intervals hold the truth with kq half-widths
    within the issue's 2 %."""
    from benchmarks.identify_mismatch import run_one

    row = run_one(1, True, speeds=(0.02, 0.08, 0.25), hold_s=0.8)
    assert row["status"] != "failed", row["reasons"]
    assert row["model"]["valve_order"] == 2 and row["model"]["delay_samples"] == 1, row["model_selection"]
    for name in ("kq1", "kq2", "beta_e"):
        p = row["params"][name]
        assert p["covered"], (name, p)
    for name in ("kq1", "kq2"):
        assert row["params"][name]["rel_half_width"] <= 0.02
