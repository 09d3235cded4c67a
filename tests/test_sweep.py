"""hydroarc sweep: grid parsing and checks, point layout, aggregation, sharding helpers, and
the grid evaluation against independent single rollouts."""

from __future__ import annotations

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydroarc_jax  # noqa: F401  (float64)
from hydroarc_jax import gains_files, plant, plant_files, sensors
from hydroarc_jax.errors import InputError
from hydroarc.cli import main
from hydroarc_jax import parallel
from hydroarc_jax.controllers import make_controller
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.params import ArcGains, SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.rollout import Metrics, rollout_jit
from tuning import sweep as sw

# -- parsing and checks (no simulation) --------------------------------------------------


def test_grid_spec_is_inclusive_linspace():
    name, axis = sw.parse_grid_spec("kp=5:40:8", "arc1")
    assert name == "kp"
    np.testing.assert_array_equal(axis, np.linspace(5.0, 40.0, 8))
    assert axis[0] == 5.0 and axis[-1] == 40.0 and len(axis) == 8
    assert sw.parse_grid_spec("gamma2=0:0.3:4", "arc1")[1][0] == 0.0  # zero rate allowed
    assert sw.parse_fixed_spec("k3s=19", "arc1") == ("k3s", 19.0)
    assert sw.parse_grid_spec("Kp=50:200:3", "pid")[0] == "Kp"


@pytest.mark.parametrize("spec, fragment", [
    ("kq=5:40:8", "valid names: kp, k2s, k3s, gamma1, gamma2, gamma3, gamma4, gamma5, gamma6, w2, w3, wf"),
    ("kp=40:5:8", "reversed range"),
    ("kp=5:5:3", "empty range"),
    ("kp=5:40:1", "empty range"),
    ("kp=5:40:0", "empty range"),
    ("kp=-1:40:4", "must be > 0"),
    ("kp=0:40:4", "must be > 0"),
    ("gamma1=-0.1:0.2:3", "must be >= 0"),
    ("kp=5:40", "start:stop:count"),
    ("kp", "start:stop:count"),
    ("kp=a:40:3", "must be numbers"),
    ("kp=5:40:2.5", "integer"),
    ("kp=5:inf:3", "not finite"),
])
def test_bad_grid_specs(spec, fragment):
    with pytest.raises(InputError, match=None) as e:
        sw.parse_grid_spec(spec, "arc1")
    assert fragment in str(e.value)


def test_bad_fixed_and_names_per_controller():
    with pytest.raises(InputError, match="valid names: Kp, Ki, Kd, Kvff, Kaff, wf"):
        sw.parse_fixed_spec("kp=19", "pid")  # ARC name on the PID
    with pytest.raises(InputError, match="must be > 0"):
        sw.parse_fixed_spec("k3s=0", "arc1")
    with pytest.raises(InputError, match="name=value"):
        sw.parse_fixed_spec("k3s", "arc1")
    with pytest.raises(InputError, match="both as a grid axis and as a fixed"):
        sw.check_grid("arc1", {"kp": np.array([1.0, 2.0])}, {"kp": 3.0})
    with pytest.raises(InputError, match="grid is empty"):
        sw.check_grid("arc1", {}, {})


def test_payload_range():
    assert sw.parse_payloads("0,15,30,45")[0] == [0.0, 15.0, 30.0, 45.0]
    with pytest.raises(InputError, match="allow-payload-outside"):
        sw.parse_payloads("0,60")
    vals, warnings = sw.parse_payloads("0,60", allow_outside=True)
    assert vals == [0.0, 60.0] and len(warnings) == 1 and "60" in warnings[0]
    with pytest.raises(InputError, match=">= 0"):
        sw.parse_payloads("-5", allow_outside=True)
    with pytest.raises(InputError):
        sw.parse_payloads("a,b")
    with pytest.raises(InputError, match="unknown experiment"):
        sw.check_experiments(["fast"])
    with pytest.raises(InputError, match="valid: mean_max_error_m"):
        sw.check_rank_by("max_error", ["fast-p2p"])


# -- layout, aggregation, selection ------------------------------------------------------


def test_grid_points_c_order_and_split_roundtrip():
    grid = {"kp": np.array([1.0, 2.0, 3.0]), "k2s": np.array([10.0, 20.0])}
    pts = sw.grid_points(grid)
    np.testing.assert_array_equal(pts["kp"], [1, 1, 2, 2, 3, 3])
    np.testing.assert_array_equal(pts["k2s"], [10, 20, 10, 20, 10, 20])
    K, K2 = np.meshgrid(grid["kp"], grid["k2s"], indexing="ij")
    np.testing.assert_array_equal(pts["kp"].reshape(3, 2), K)
    np.testing.assert_array_equal(pts["k2s"].reshape(3, 2), K2)
    # Splitting into 4 parts covers every point once, in order.
    slices = [sw.split_points(pts, 4, i) for i in range(4)]
    np.testing.assert_array_equal(np.concatenate([p["kp"] for p, _ in slices]), pts["kp"])
    assert sum(s.stop - s.start for _, s in slices) == 6


def _fake_metrics(G, P, S, rng, diverged=None):
    fields = {f: rng.uniform(0.1, 2.0, size=(G, P, S)) for f in Metrics._fields}
    fields["diverged"] = np.zeros((G, P, S), bool) if diverged is None else diverged
    fields["diverged_step"] = np.where(fields["diverged"], 5, -1)
    return Metrics(**fields)


def test_aggregate_against_numpy_and_best_skips_diverged():
    rng = np.random.default_rng(0)
    div = np.zeros((4, 2, 3), bool)
    div[1, 0, 2] = True  # point 1 diverged in one of 6 scenarios of fast-p2p
    raw = {"fast-p2p": _fake_metrics(4, 2, 3, rng, div), "sine": _fake_metrics(4, 2, 3, rng)}
    agg = sw.aggregate(raw)
    me = np.concatenate([raw["fast-p2p"].max_error.reshape(4, 6),
                         raw["sine"].max_error.reshape(4, 6)], axis=1)
    np.testing.assert_allclose(agg["mean_max_error_m"], me.mean(1), rtol=1e-15)
    np.testing.assert_allclose(agg["max_max_error_m"], me.max(1), rtol=1e-15)
    np.testing.assert_allclose(agg["fast-p2p:mean_max_error_m"],
                               raw["fast-p2p"].max_error.reshape(4, 6).mean(1), rtol=1e-15)
    np.testing.assert_allclose(agg["diverged_fraction"], [0, 1 / 12, 0, 0])
    pmin = np.minimum(np.concatenate([raw[e].p1_min.reshape(4, 6) for e in raw], 1).min(1),
                      np.concatenate([raw[e].p2_min.reshape(4, 6) for e in raw], 1).min(1))
    np.testing.assert_array_equal(agg["p_min_Pa"], pmin)
    assert set(sw.metric_names(list(raw))) == set(agg)
    # Make the diverged point the lowest error: it must not be chosen.
    agg["mean_max_error_m"][1] = 0.0
    expected = np.array(agg["mean_max_error_m"])
    expected[1] = np.inf
    assert sw.best_index(agg) == int(np.argmin(expected)) != 1
    # Every point diverged somewhere: fall back to the lowest error overall.
    agg["diverged_fraction"][:] = 0.5
    assert sw.best_index(agg) == 1
    # concat_raw inverts a split along points.
    halves = [{e: Metrics(*(a[sl] for a in m)) for e, m in raw.items()}
              for sl in (slice(0, 2), slice(2, 4))]
    back = sw.concat_raw(halves)
    for e in raw:
        for f in Metrics._fields:
            np.testing.assert_array_equal(getattr(back[e], f), getattr(raw[e], f))


def test_apply_values_puts_gamma_into_the_vector():
    g = sw.apply_values(ArcGains(), {"kp": 30.0, "gamma1": 0.02, "gamma2": 0.3})
    assert float(g.kp) == 30.0 and float(g.k2s) == 19.0
    np.testing.assert_array_equal(np.asarray(g.gamma), [0.02, 0.3, 0, 0, 0, 0])
    assert sw.gain_value(g, "gamma2") == 0.3


# -- sharding helpers --------------------------------------------------------------------


def test_sharded_vmap_pads_and_matches_vmap():
    def f(row, shared):
        return {"y": jnp.sin(row["a"]) * shared + row["b"].sum()}

    rng = np.random.default_rng(1)
    run = parallel.shard_vmap(f, shared=True)
    for n in (1, 3, 5):
        batch = {"a": jnp.asarray(rng.normal(size=n)), "b": jnp.asarray(rng.normal(size=(n, 2)))}
        out = run(batch, jnp.asarray(2.5))
        ref = jax.vmap(f, in_axes=(0, None))(batch, 2.5)
        assert out["y"].shape == (n,)
        # not bit-equal: a constant-folded shared scalar may round differently by an ulp
        np.testing.assert_allclose(np.asarray(out["y"]), np.asarray(ref["y"]), rtol=1e-15)
    padded = parallel._pad({"a": jnp.arange(3.0)}, 6)
    np.testing.assert_array_equal(np.asarray(padded["a"]), [0, 1, 2, 2, 2, 2])


# -- the evaluation itself ----------------------------------------------------------------

DURATION = 0.5  # s: short rollouts keep the test fast; the move starts at 0.2 s


def test_grid_points_match_independent_rollouts():
    """Each grid point's metrics equal a plain rollout of the same gains (the mapping of a
    column to a gain, gamma2 to gamma[1], payload and noise seed is right; the last chunk
    of 3 is padded, so the padding is exercised too)."""
    params = plant_files.load_params()
    grid = {"kp": np.array([10.0, 30.0]), "gamma2": np.array([0.0, 0.3])}
    payloads, seeds = [0.0, 45.0], [0, 3]
    pts = sw.grid_points(grid)
    base = ArcGains()._replace(k3s=25.0)
    raw = sw.evaluate_points("arc1", pts, base, params, payloads, ["fast-p2p"], seeds,
                             chunk_size=3, duration=DURATION)["fast-p2p"]
    assert raw.max_error.shape == (4, 2, 2)
    exp = get_experiment("fast-p2p")
    x_ref = jnp.asarray(exp.x_ref(1e-3, DURATION))
    s0 = plant.initial_state(params, x0=exp.x0)
    for i in (0, 3):  # corners of the grid
        g = sw.apply_values(base, {"kp": pts["kp"][i], "gamma2": pts["gamma2"][i]})
        ctrl = make_controller("arc1", g, params, Ts=1e-3)
        for p, pay in enumerate(payloads):
            for s, seed in enumerate(seeds):
                nz = sensors.make_noise(jax.random.PRNGKey(seed), x_ref.shape[0])
                _, m = rollout_jit(ctrl, params._replace(payload_kg=pay), s0, x_ref, nz,
                                   SensorParams(), PlantConfig(), record=False)
                for f in ("max_error", "rms_error", "p2_max", "saturation_fraction"):
                    np.testing.assert_allclose(getattr(raw, f)[i, p, s], float(getattr(m, f)),
                                               rtol=1e-9, err_msg=f"{f} point {i}")
    # The gains matter (a test that could fail if the columns were ignored).
    assert raw.max_error[0].mean() > 1.2 * raw.max_error[3].mean()


def test_cli_sweep_writes_csv_json_heatmap(tmp_path, capsys):
    out = tmp_path / "sw"
    rc = main(["sweep", "--grid", "kp=10:30:2", "--grid", "k2s=10:30:3", "--fixed", "k3s=19",
               "--payloads-kg", "0,45", "--duration", str(DURATION), "--out", str(out)])
    assert rc == 0
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(rows) == 6
    assert [float(r["kp"]) for r in rows] == [10, 10, 10, 30, 30, 30]
    assert all(float(r["k3s"]) == 19.0 for r in rows)
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["grid_shape"] == [2, 3] and len(doc["points"]) == 6
    best = doc["best"]
    errs = [float(r["mean_max_error_m"]) for r in rows]
    ok = [float(r["diverged_fraction"]) == 0 for r in rows]
    assert best["index"] == int(np.argmin(np.where(ok, errs, np.inf)))
    assert best["gains"]["k3s"] == 19.0 and best["gains"]["kp"] == float(rows[best["index"]]["kp"])
    assert doc["reference"]["values"]["kp"] == 19.0
    assert doc["reference"]["metrics"]["mean_max_error_m"] > 0
    assert (out / "heatmap_kp_k2s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    name, g, gdoc = gains_files.load_gains(out / "best_gains.json", "arc1")
    assert gdoc["validated"] is False and float(g.kp) == best["gains"]["kp"] and g.k3s == 19.0
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize("argv", [
    ["--grid", "kq=1:2:3"],
    ["--grid", "kp=40:5:8"],
    ["--grid", "kp=5:40:8", "--fixed", "k3s=-1"],
    ["--grid", "kp=5:40:8", "--payloads-kg", "0,50"],
    ["--grid", "kp=5:40:8", "--experiments", "fast"],
    ["--grid", "kp=5:40:8", "--grid", "kp=1:2:2"],
    ["--grid", "kp=5:40:8", "--rank-by", "nope"],
    ["--grid", "kp=5:40:8", "--params", "/nonexistent/params.json"],
    [],
])
def test_cli_bad_input_exit_2_nothing_written(tmp_path, capsys, argv):
    out = tmp_path / "sw"
    assert main(["sweep", *argv, "--out", str(out)]) == 2
    assert not out.exists()
    err = capsys.readouterr().err
    assert "error" in err
    if "kq=1:2:3" in argv:
        assert "valid names: kp, k2s, k3s" in err


def test_report_from_fake_results_marks_divergence_and_writes_everything(tmp_path):
    """The report layer alone (no rollouts): a 3-D grid with diverged points, errors over
    three decades (log colour scale), the paper's point outside one axis."""
    rng = np.random.default_rng(2)
    grid = {"kp": np.array([5.0, 20.0, 60.0]), "k2s": np.array([10.0, 30.0]),
            "gamma2": np.array([0.5, 1.0])}  # paper's gamma2 = 0.15 is outside
    pts = sw.grid_points(grid)
    G = sw.n_points(pts)
    div = np.zeros((G, 2, 1), bool)
    div[0] = True  # the first point diverges in every scenario
    raw = {"fast-p2p": _fake_metrics(G, 2, 1, rng, div)}
    raw["fast-p2p"] = raw["fast-p2p"]._replace(
        max_error=np.logspace(-4, -1, G)[:, None, None] * np.ones((G, 2, 1)))
    ref_raw = {"fast-p2p": _fake_metrics(1, 2, 1, rng)}
    res = sw.summarize("arc1", grid, {"k3s": 19.0}, ArcGains(), pts, raw, [0.0, 45.0],
                       ["fast-p2p"], [0], "mean_max_error_m",
                       {n: sw.gain_value(ArcGains(), n) for n in sw.sweep_names("arc1")}, ref_raw)
    assert res.best_index == 1  # point 0 has the lowest error but diverged
    from tuning.sweep_report import write_sweep_outputs

    paths = write_sweep_outputs(res, tmp_path / "r")
    names = sorted(p.name for p in paths)
    assert names == ["best_gains.json", "heatmap_k2s_gamma2.png", "heatmap_kp_gamma2.png",
                     "heatmap_kp_k2s.png", "sweep.csv", "sweep.json"]
    doc = json.loads((tmp_path / "r" / "sweep.json").read_text())
    assert doc["best"]["index"] == 1 and doc["points"][0]["diverged_fraction"] == 1.0
    assert doc["best_over_reference"]["mean_max_error_m"] == pytest.approx(
        res.metrics["mean_max_error_m"][1] / res.reference_metrics["mean_max_error_m"])
