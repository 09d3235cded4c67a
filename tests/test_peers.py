"""The benchmark peers simulate the same closed loop as the JAX rollout.

Their timings in ``benchmarks/rollout.py`` only mean something if they compute the same
thing: the numba peer must reproduce the JAX trajectories to rounding error (same noise
inputs, max |dx| < 1e-9 m over the 4 s fast-p2p in float64, full truth plant), the scipy peer
to its integrator's tolerance.
"""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hydroarc_jax  # noqa: F401  (float64)
from hydroarc_jax import plant_files, sensors
from hydroarc_jax.params import SensorParams
from hydroarc_jax.plant import PlantConfig
from hydroarc_jax.rollout import rollout
from hydroarc_jax.simulate import build, default_gains

# benchmarks/ is not part of the package: import it from the source tree.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
numba_arc = pytest.importorskip("benchmarks.peers.numba_arc", exc_type=ImportError,
                                reason="numba is not installed (bench extra)")

PAYLOADS = (0.0, 15.0, 45.0)


def _jax_batch(payloads, duration=None):
    params = plant_files.load_params()
    ctrl, s0, x_ref = build("arc1", "fast-p2p", params, duration=duration)
    T = x_ref.shape[0]
    keys = jax.random.split(jax.random.PRNGKey(7), len(payloads))
    noise = jax.vmap(lambda k: sensors.make_noise(k, T))(keys)
    run = jax.jit(jax.vmap(lambda pay, nz: rollout(
        ctrl, params._replace(payload_kg=pay), s0, x_ref, nz, SensorParams(), PlantConfig(),
        record=True)))
    series, m = run(jnp.asarray(payloads), noise)
    return params, s0, x_ref, np.asarray(noise), np.asarray(series), m


@pytest.fixture(scope="module")
def jax4s():
    """The JAX rollout of the three payloads over fast-p2p's 4 s, compiled and run once for
    the three tests (a rollout is causal: its first n steps are those of the n-step run on
    the first n inputs, so the shorter comparisons cut this one)."""
    return _jax_batch(PAYLOADS)


def test_numba_peer_reproduces_jax_trajectories_over_4s(jax4s):
    params, s0, x_ref, noise, series, m = jax4s
    assert x_ref.shape[0] == 4000
    truth = [params._replace(payload_kg=p) for p in PAYLOADS]
    met, xs = numba_arc.run(truth, params, default_gains("arc1"), SensorParams(), s0, x_ref,
                            noise, record=True)
    dx = np.abs(xs - series[:, :, 1]).max()
    assert dx < 1e-9, f"numba peer differs from the JAX rollout by {dx:.3e} m"
    # The loop is not trivially static: the arm travels 0.2 m and the payload matters.
    assert np.ptp(series[0, :, 1]) > 0.19
    assert abs(float(m.max_error[2]) - float(m.max_error[0])) > 1e-4
    np.testing.assert_allclose(met[:, 1], np.asarray(m.max_error), rtol=1e-9)
    np.testing.assert_allclose(met[:, 0], np.asarray(m.rms_error), rtol=1e-9)
    assert np.all(met[:, 7] == -1) and not bool(np.any(m.diverged))


def test_numba_peer_detects_a_changed_model(jax4s):
    """The equality above is not vacuous: 1 % more bulk modulus moves x by far more."""
    params, s0, x_ref, noise, series, _ = jax4s
    n = 1000  # the first second, payload 0 kg
    truth = [params._replace(beta_e=params.beta_e * 1.01)]
    _, xs = numba_arc.run(truth, params, default_gains("arc1"), SensorParams(), s0, x_ref[:n],
                          np.ascontiguousarray(noise[:1, :n]), record=True)
    assert np.abs(xs - series[:1, :n, 1]).max() > 1e-7


def test_scipy_peer_matches_to_integrator_tolerance(jax4s):
    pytest.importorskip("scipy")
    from benchmarks.peers import scipy_arc

    params, s0, x_ref, noise, series, _ = jax4s
    n = 300  # 0.3 s, payload 15 kg
    assert PAYLOADS[1] == 15.0
    xs, _, nfev = scipy_arc.simulate(params._replace(payload_kg=15.0), params,
                                     default_gains("arc1"), SensorParams(), s0, x_ref[:n],
                                     noise[1, :n])
    assert nfev >= 6 * n  # at least one adaptive RK45 step per period
    assert np.abs(xs - series[1, :n, 1]).max() < 1e-7
