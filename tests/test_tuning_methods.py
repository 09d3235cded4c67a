"""The constrained tuner: constraints and the augmented Lagrangian, the population batch,
CMA-ES (pycma) and the hybrid, exact resume of every method, the Pareto front and --pick.

Every run uses one tiny problem (fast-p2p cut to 0.3 s at 0 kg, one seed, the nominal plant)
and one tiny acceptance spec, so the compiled programs are shared across the tests; the
standstill test adds one problem that holds still (2.1 s at 45 kg)."""

import dataclasses
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import gains_files, plant_files
from hydroarc_jax.params import ArcGains
from hydroarc_jax.rollout import Metrics
from tuning.config import (CheckpointConfig, OptimiserConfig, ScenarioConfig, ValidationConfig,
                           corners)
from tuning.constraints import (ALState, Limits, al_penalty, al_update, better,
                                build_constraints, constraint_values, scales, violation)
from tuning.gain_space import GainSpace
from tuning.pareto import check_rule, mark_front, pareto_front, pick, pick_from_dir, \
    write_pareto_outputs
from tuning.problem import TuningProblem
from tuning.tune import CHECKPOINT_FILE, run_tuning

from conftest import write_tiny_acceptance

PARAMS = plant_files.load_params()
TINY = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(0.0,), seeds=(1,),
                      perturbations=({},), horizon_s=0.3)
POP = 4


def tiny_spec(tmp_path):
    """The bundled acceptance on one held-out scenario of 0.3 s (see conftest)."""
    return write_tiny_acceptance(tmp_path)


def _opt(method="cma", iterations=4, **kw):
    return OptimiserConfig(method=method, iterations=iterations, popsize=POP, sigma0=0.3,
                           **kw)


# -- constraints and the augmented Lagrangian (no rollout) ----------------------------------

def _labels():
    out = []
    for e in ("fast-p2p", "sine"):
        for p in (0.0, 45.0):
            for pert in ({}, {"valve_hz": 0.7}):
                for s in (0, 1):
                    out.append({"experiment": e, "payload_kg": p, "perturbation": pert,
                                "seed": s})
    return out


def test_constraint_structure_follows_the_acceptance_grouping():
    labels = _labels()
    cset = build_constraints(labels, Limits(), {"fast-p2p": True, "sine": False},
                             {("fast-p2p", 45.0): False})
    names = set(cset.names)
    # standstill per (experiment, payload) over perturbations and seeds, only with a hold
    assert "hold_u_std[fast-p2p 45 kg]" in names and "hold_p2_pp[fast-p2p 0 kg]" in names
    assert not any(n.startswith("hold_") and "sine" in n for n in names)
    assert "hold_p1_pp[fast-p2p 0 kg]" not in names  # the spec does not limit p1
    # tracking only where the move is feasible
    assert "max_error[fast-p2p 0 kg]" in names and "max_error[fast-p2p 45 kg]" not in names
    assert "rms_error[sine 45 kg]" in names
    # chatter and saturation per experiment
    assert {"chatter[fast-p2p]", "chatter[sine]", "saturation[sine]"} <= names
    j = cset.names.index("hold_u_std[fast-p2p 45 kg]")
    assert len(cset.members[j]) == 4  # 2 perturbations x 2 seeds
    assert hash(cset) == hash(build_constraints(labels, Limits(), {"fast-p2p": True},
                                                {("fast-p2p", 45.0): False}))
    assert Limits.none() and build_constraints(labels, Limits.none(), {"fast-p2p": True}).size == 0


def test_constraint_values_worst_and_mean_and_limits():
    labels = [{"experiment": "fast-p2p", "payload_kg": 0.0, "perturbation": {}, "seed": s}
              for s in (0, 1)]
    cset = build_constraints(labels, Limits(), {"fast-p2p": True})
    z = jnp.zeros(2)
    m = Metrics(rms_error=z, max_error=z, final_error=z, rms_error_ref=z, max_error_ref=z,
                max_abs_u=z, saturation_fraction=jnp.array([0.0, 0.02]), p1_min=z, p1_max=z,
                p2_min=z, p2_max=z, diverged=jnp.zeros(2, bool), diverged_step=z - 1,
                du_rms=jnp.array([1.0, 2.0]), max_error_settled=jnp.array([1e-3, 3e-3]),
                rms_error_settled=jnp.array([1e-4, 1e-4]), hold_u_std=jnp.array([0.2, 0.5]),
                hold_p2_pp=jnp.array([0.5e6, 0.8e6]), hold_osc_amp=jnp.array([0.3, 0.01]),
                hold_osc_floor=jnp.array([0.01, 0.01]))
    ref = np.ones(cset.size)
    j = {n.split("[")[0]: i for i, n in enumerate(cset.names)}
    ref[j["chatter"]] = 1.0
    ref[j["max_error"]] = 2e-3
    ref[j["saturation"]] = 0.0
    lim = Limits()
    sc = scales(cset, lim, ref)
    g = np.asarray(constraint_values(m, cset, jnp.asarray(sc), (0.135, 5.4)))
    assert g[j["hold_u_std"]] == pytest.approx(0.5 / 0.36 - 1)  # the worst seed
    assert g[j["hold_p2_pp"]] == pytest.approx(0.8 / 0.9 - 1)
    assert g[j["chatter"]] == pytest.approx(1.5 / 1.05 - 1)  # the mean, x initial
    assert g[j["max_error"]] == pytest.approx(2e-3 / (1.025 * 2e-3 + 5e-5) - 1)
    assert g[j["saturation"]] == pytest.approx(0.01 / 0.0025 - 1)
    # oscillation: flagged only where the amplitude beats both the floor and the minimum
    assert g[j["hold_osc"]] == pytest.approx(min(0.3 / 0.135, 0.3 / (5.4 * 0.01)) - 1)
    assert violation(g) == pytest.approx(max(g))


def test_augmented_lagrangian():
    g = np.array([-0.5, 0.2])
    assert float(al_penalty(g, np.zeros(2), 10.0)) == pytest.approx(0.5 * 10 * 0.2**2)
    # an inactive constraint with a multiplier contributes -lam^2 / (2 mu) at most
    assert float(al_penalty(np.array([-1.0]), np.array([1.0]), 10.0)) == pytest.approx(-0.05)
    st = ALState([0.0, 0.0], 10.0)
    st2 = al_update(st, g)
    assert st2.lam == [0.0, pytest.approx(2.0)] and st2.mu == 10.0
    st3 = al_update(st2, np.array([-0.5, 0.19]))  # the violation did not shrink: grow mu
    assert st3.mu == 20.0 and st3.lam[1] == pytest.approx(3.9)
    st4 = al_update(st3, np.array([-0.5, 0.01]))  # it shrank: keep mu
    assert st4.mu == 20.0 and st4.lam[1] == pytest.approx(4.1)
    assert ALState.from_dict(st4.to_dict()) == st4
    assert better(5.0, 0.0, 1.0, 0.1) and not better(1.0, 0.1, 5.0, 0.0)
    assert better(1.0, 0.0, 2.0, 0.0) and better(9.0, 0.1, 1.0, 0.2)
    assert not better(float("nan"), 0.0, 1.0, 0.0)


# -- the batched evaluators through the real rollout -----------------------------------------

@pytest.fixture(scope="module")
def tiny_problem():
    space = GainSpace.create("arc1", ArcGains())
    return TuningProblem.create("arc1", PARAMS, space, TINY, block=POP)


def test_population_batch_equals_one_by_one(tiny_problem):
    prob = tiny_problem
    th0 = prob.space.initial_theta()
    pop = np.stack([th0, th0 + 0.1, th0 - 0.1])  # padded to the block of 4
    ev = prob.evaluate(pop)
    assert ev["f"].shape == (3,) and ev["g"].shape == (3, prob.cset.size)
    for i in range(3):
        one = prob.evaluate(pop[i:i + 1])
        np.testing.assert_array_equal(one["f"], ev["f"][i:i + 1])
        np.testing.assert_array_equal(one["g"], ev["g"][i:i + 1])
    # the reference is the initial gains: relative constraints sit at their limit's margin
    j = prob.cset.names.index("max_error[fast-p2p 0 kg]")
    assert ev["g"][0, j] == pytest.approx(prob.reference[j] / prob.scale[j] - 1)
    assert prob.initial_f == pytest.approx(float(ev["f"][0]))


def test_relative_limits_from_reference_gains(tiny_problem):
    # a search that starts elsewhere (here kp 25, the schedule on) takes its relative limits
    # from the reference gains (the gate's): equal to a problem that starts at the reference
    start = ArcGains(kp=25.0, gamma_hold=0.05)
    space = GainSpace.create("arc1", start)
    prob = TuningProblem.create("arc1", PARAMS, space, TINY, block=POP, reference=ArcGains())
    np.testing.assert_array_equal(prob.reference, tiny_problem.reference)
    own = TuningProblem.create("arc1", PARAMS, space, TINY, block=POP)
    assert not np.array_equal(own.reference, tiny_problem.reference)
    assert prob.initial_f == own.initial_f  # the start's objective is still the start's


def test_cma_never_returns_worse_than_its_start(tmp_path):
    # one generation of wild steps (sigma 2 in log space) from the paper's gains: every
    # candidate is worse than the start, so the start comes back, exactly, and says so
    # (limits the start meets exactly: no more chatter, no more error than its own)
    opt = OptimiserConfig(method="cma", iterations=1, popsize=POP, sigma0=2.0,
                          limits=Limits().with_(chatter_ratio=1.0, error_ratio=1.0,
                                                error_abs_m=0.0))
    r = run_tuning("arc1", None, None, TINY, opt, CheckpointConfig(None),
                   ValidationConfig(enabled=False), progress=False)
    assert r.provenance["kept_start"] is True and r.best_iteration == -1
    assert gains_files.gains_document("arc1", r.gains) == gains_files.gains_document(
        "arc1", gains_files.load_gains(None, "arc1")[1])
    assert r.final_loss == pytest.approx(r.initial_loss, rel=1e-12)
    assert r.feasible  # the start meets the limits; no candidate of the generation did


def test_experiments_with_their_own_horizons():
    # fast-p2p cut to 0.3 s and the sine to 0.5 s: two vmapped groups, joined before the
    # loss; the mean objective is the mean of the two one-experiment problems' objectives,
    # in both evaluators
    space = GainSpace.create("arc1", ArcGains())
    scen = dataclasses.replace(TINY, experiments=("fast-p2p", "sine"),
                               horizons_by_experiment={"sine": 0.5})
    assert scen.horizon_for("sine") == 0.5 and scen.horizon_for("fast-p2p") == 0.3
    both = TuningProblem.create("arc1", PARAMS, space, scen, block=POP)
    assert len(both.batch) == 2 and [b.x_ref.shape[1] for b in both.batch] == [300, 500]
    singles = [TuningProblem.create("arc1", PARAMS, space, dataclasses.replace(
        TINY, experiments=(e,), horizon_s=h), block=POP) for e, h in (("fast-p2p", 0.3),
                                                                     ("sine", 0.5))]
    th = space.initial_theta()
    f_both = float(both.evaluate(th[None, :])["f"][0])
    f_each = [float(p.evaluate(th[None, :])["f"][0]) for p in singles]
    assert f_both == pytest.approx(np.mean(f_each), rel=1e-12)
    grad_prob = TuningProblem.create("arc1", PARAMS, space, scen)
    (_, aux), grad = grad_prob.value_and_grad(th, np.zeros(grad_prob.cset.size), 1.0)
    assert float(aux["f"]) == pytest.approx(f_both, rel=1e-12) and np.all(np.isfinite(grad))
    with pytest.raises(ValueError, match="not a tuning experiment"):
        dataclasses.replace(TINY, horizons_by_experiment={"sine": 1.0})


def test_the_tuner_sees_standstill():
    """On a horizon that holds still after the move, the paper's gains violate the
    standstill limit at 45 kg (their 7 Hz limit cycle) and a ten times slower theta2
    adaptation meets it; both the forward (CMA-ES) and the gradient evaluator say so."""
    scen = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(45.0,), seeds=(1,),
                          perturbations=({},), horizon_s=2.1)
    space = GainSpace.create("arc1", ArcGains())
    prob = TuningProblem.create("arc1", PARAMS, space, scen, block=2)
    assert prob.hold_s["fast-p2p"] >= 0.5
    quiet = space.initial_theta().copy()
    quiet[space.names.index("gamma2")] = math.log(0.015)
    ev = prob.evaluate(np.stack([space.initial_theta(), quiet]))
    j = prob.cset.names.index("hold_u_std[fast-p2p 45 kg]")
    assert ev["g"][0, j] > 0.5 > 0.0 > ev["g"][1, j]
    k = prob.cset.names.index("hold_osc[fast-p2p 45 kg]")
    assert ev["g"][0, k] > 0.0 > ev["g"][1, k]


# -- methods and exact resume --------------------------------------------------------------

class Stop(Exception):
    pass


def _interrupt_at(n):
    def cb(row):
        if row["iteration"] == n:
            raise Stop

    return cb


@pytest.mark.parametrize("method, opt_kw, stop_at", [
    ("cma", {}, 2),
    ("adam", {"al_every": 1}, 2),
    ("hybrid", {"polish_iterations": 3}, 4),  # stopped inside the polish
])
def test_resume_is_exact_for_every_method(tmp_path, method, opt_kw, stop_at):
    opt = _opt(method, iterations=4 if method != "hybrid" else 3, **opt_kw)
    val = ValidationConfig(enabled=False)
    a = run_tuning("arc1", None, None, TINY, opt, CheckpointConfig(tmp_path / "a", 2), val,
                   progress=False)
    with pytest.raises(Stop):
        run_tuning("arc1", None, None, TINY, opt, CheckpointConfig(tmp_path / "b", 2), val,
                   progress=False, callback=_interrupt_at(stop_at))
    b = run_tuning("arc1", None, None, TINY, opt, CheckpointConfig(tmp_path / "b", 2, True),
                   val, progress=False)
    assert [r["best_loss"] for r in b.history] == [r["best_loss"] for r in a.history]
    assert b.tuned == a.tuned and b.final_loss == a.final_loss  # bit for bit
    assert b.constraints == a.constraints
    assert a.final_loss <= a.initial_loss or not a.feasible
    doc = json.loads((tmp_path / "b" / CHECKPOINT_FILE).read_text())
    assert doc["version"] == 2 and doc["format"] == "hydroarc.tune_checkpoint"
    other = dataclasses.replace(opt, learning_rate=0.1) if method == "adam" else \
        dataclasses.replace(opt, seed=7)
    with pytest.raises(ValueError, match="other settings"):
        run_tuning("arc1", None, None, TINY, other, CheckpointConfig(tmp_path / "b", 2, True),
                   val, progress=False)


def test_cma_replay_refuses_a_foreign_record_and_leaves_numpy_alone(tmp_path):
    opt = _opt("cma", iterations=2)
    val = ValidationConfig(enabled=False)
    np.random.seed(123)
    run_tuning("arc1", None, None, TINY, opt, CheckpointConfig(tmp_path, 2), val,
               progress=False)
    after = np.random.rand()
    np.random.seed(123)
    assert after == np.random.rand()  # pycma ran on its own generator state
    ck = tmp_path / CHECKPOINT_FILE
    doc = json.loads(ck.read_text())
    assert len(doc["cma"]["records"]) == 2 and len(doc["cma"]["records"][0]["X"][0]) == POP
    doc["cma"]["records"][1]["X"][0][0][0] += 1e-9  # one asked point changed
    ck.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="replay differs"):
        run_tuning("arc1", None, None, TINY, _opt("cma", iterations=3),
                   CheckpointConfig(tmp_path, 2, True), val, progress=False)


def test_cma_with_constraints_returns_the_best_feasible_point(tmp_path):
    """A chatter limit of 0.8 x the initial gains: the initial point is infeasible, the
    returned point meets the limit and CMA-ES counted its generations."""
    opt = _opt("cma", iterations=6, limits=Limits().with_(chatter_ratio=0.8))
    r = run_tuning("arc1", None, None, TINY, opt, CheckpointConfig(None),
                   ValidationConfig(enabled=False), progress=False)
    g0 = r.constraints["chatter[fast-p2p]"]
    assert r.feasible and g0 <= 0.0
    assert len(r.history) == 6 and r.method == "cma"
    assert r.provenance["constraints"]["max_violation"] == 0.0


# -- the Pareto front ----------------------------------------------------------------------

def test_pareto_front_pick_and_repick(tmp_path):
    spec = tiny_spec(tmp_path)
    res = pareto_front("arc1", None, None, TINY,
                       OptimiserConfig(iterations=3, popsize=2, sigma0=0.3),
                       ("chatter", (0.8, 1.2)), CheckpointConfig(tmp_path / "front"),
                       ValidationConfig(acceptance=spec), progress=False)
    assert len(res.points) == 2 and res.points[0].limit == 0.8
    assert all(math.isfinite(p.error_mm) and math.isfinite(p.chatter_ratio) for p in res.points)
    assert res.initial["chatter_ratio"] == 1.0
    # the front is non-dominated among validated points; pick rules
    for p in res.points:
        p.validated = True  # the rules on a front where both passed
    mark_front(res.points)
    assert any(p.on_front for p in res.points)
    lo = min(res.points, key=lambda p: p.error_mm)
    assert pick(res, "min-error") is lo
    assert pick(res, "min-chatter") is min(res.points, key=lambda p: p.chatter_ratio)
    assert pick(res, "knee").on_front
    # (rounded up: a limit printed with 6 decimals must not fall below the largest ratio)
    top = math.ceil(max(p.chatter_ratio for p in res.points) * 1e6) / 1e6
    assert pick(res, f"chatter<={top:.6f}") is lo
    with pytest.raises(ValueError, match="no validated point"):
        pick(res, "chatter<=0.0001")
    for bad in ("fastest", "chatter<=x"):
        with pytest.raises(ValueError, match="unknown pick rule"):
            check_rule(bad)
    paths = write_pareto_outputs(res, tmp_path / "front", "min-error", plot=True)
    for key in ("csv", "md", "png", "json", "gains"):
        assert paths[key].is_file(), key
    _, gains, doc = gains_files.load_gains(paths["gains"], "arc1")
    assert doc["provenance"]["pareto_point"]["index"] == lo.index
    idx, path = pick_from_dir(tmp_path / "front", "min-chatter")
    assert idx == pick(res, "min-chatter").index
    assert json.loads((tmp_path / "front" / "pareto.json").read_text())["picked"]["index"] == idx
    # each point's gains and validation are on disk
    for p in res.points:
        assert (tmp_path / "front" / "points" / str(p.index) / "validation.json").is_file()


def test_coordinate_steps_follow_the_box():
    from tuning.cma_search import coordinate_stds

    space = GainSpace.create("arc1", ArcGains())
    stds = coordinate_stds(*space.log_bounds())
    assert stds[:3] == [1.0, 1.0, 1.0] and 2.5 < stds[3] == stds[4] <= 3.0  # gammas: 7 decades


def test_perturbation_corners_and_valve_bandwidth():
    assert corners({}) == ((),)
    c = corners({"beta_e": 0.2, "valve_hz": -0.3})
    assert dict(c[1]) == {"beta_e": 0.8, "valve_hz": 1.3}  # low oil stiffness, fast valve
    assert dict(c[2]) == {"beta_e": 1.2, "valve_hz": pytest.approx(0.7)}
    d = ScenarioConfig()
    assert [dict(p) for p in d.perturbations] == [{}, {"valve_hz": 0.7}, {"valve_hz": 1.3}]
    assert d.horizon_s >= 4.0 and "slow-p2p" in d.experiments


# -- two CPU devices -------------------------------------------------------------------------

SHARDED = r"""
import sys, numpy as np
import hydroarc_jax
from hydroarc_jax.parallel import configure_cpu_devices, batch_mesh
configure_cpu_devices(2)
import jax
from hydroarc_jax import gains_files, plant_files
from hydroarc_jax.params import ArcGains
from tuning.config import ScenarioConfig
from tuning.gain_space import GainSpace
from tuning.problem import TuningProblem
scen = ScenarioConfig(experiments=("fast-p2p",), payloads_kg=(0.0, 45.0, 22.5), seeds=(1,),
                      perturbations=({},), horizon_s=0.3)
# two horizon groups of 3 scenarios each (odd: each group padded for the devices, then cut)
grouped = ScenarioConfig(experiments=("fast-p2p", "sine"), payloads_kg=(0.0, 45.0, 22.5),
                         seeds=(1,), perturbations=({},), horizon_s=0.3,
                         horizons_by_experiment={"sine": 0.4})
space = GainSpace.create("arc1", ArcGains())
out = {}
for name, devs in (("two", jax.devices()), ("one", jax.devices()[:1])):
    row = []
    for sc in (scen, grouped):
        p = TuningProblem.create("arc1", plant_files.load_params(), space, sc, devices=devs,
                                 block=3)
        th = space.initial_theta()
        ev = p.evaluate(np.stack([th, th + 0.05, th - 0.05]))  # 3 rows over 2 devices: padded
        (v, aux), g = p.value_and_grad(th, np.ones(p.cset.size), 10.0)  # 3 scenarios: padded
        row += [ev["f"], ev["g"], v, g]
    out[name] = row + [p.n_devices]
assert out["two"][-1] == 2 and out["one"][-1] == 1
np.savez(sys.argv[1], **{f"{k}_{i}": np.asarray(x) for k, t in out.items()
                         for i, x in enumerate(t[:-1])})
"""


@pytest.mark.slow
def test_population_and_gradient_sharded_over_two_devices(tmp_path):
    """The population batch (shard_vmap) and the gradient (shard_map over scenarios) on two
    CPU devices equal the one-device results (odd sizes: padding dropped)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("XLA_FLAGS", None)
    env.pop("JAX_NUM_CPU_DEVICES", None)
    out = tmp_path / "r.npz"
    proc = subprocess.run([sys.executable, "-c", SHARDED, str(out)], env=env, cwd=root,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = np.load(out)
    for i in range(8):  # 0-3 one horizon, 4-7 two horizon groups
        np.testing.assert_allclose(r[f"two_{i}"], r[f"one_{i}"], rtol=1e-10, atol=1e-12)


def test_the_progress_best_is_the_summary(tmp_path):
    """The bar shows each generation's best (feasible first, the start counted); the run's
    summary reports the same point: the last row's best equals the final objective."""
    rows = []
    r = run_tuning("arc1", None, None, TINY, _opt("cma", iterations=2), CheckpointConfig(None),
                   ValidationConfig(enabled=False), progress=False, callback=rows.append)
    assert rows[-1]["best_loss"] == r.final_loss
    assert rows[-1]["best_violation"] == violation(list(r.constraints.values()))
