"""Rollout metrics the acceptance needs: divergence causes, settled errors, hold windows and
the oscillation detector, each checked against the recorded series or a known signal."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydroarc_jax import PlantConfig, PlantParams, plant
from hydroarc_jax.experiments import get_experiment
from hydroarc_jax.params import ArcGains
from hydroarc_jax.rollout import (DIVERGED_CAUSES, OSC_FREQS_HZ, SETTLE_S, default_hold_window,
                                  rollout_jit)
from hydroarc_jax.simulate import simulate

TRUTH = PlantConfig(valve_order=1)
#: The gains `make demo` tuned before this round (issue 9): they buzz at 11-12 Hz at rest.
DEMO = ArcGains(kp=28.8, k2s=23.7, k3s=26.8, gamma=(0.0113, 0.443, 0.0, 0.0, 0.0, 0.0))


def _fft_peak(u, Ts=1e-3):
    """(frequency, amplitude) of the largest 2-20 Hz line of the mean-removed series, with
    the series zero-padded 8x (a reference independent of the rollout's Goertzel bank)."""
    u = np.asarray(u) - np.mean(u)
    n = 8 * len(u)
    spec = np.abs(np.fft.rfft(u, n)) * 2.0 / len(u)
    f = np.fft.rfftfreq(n, Ts)
    sel = (f >= 2.0) & (f <= 20.0)
    i = np.argmax(spec[sel])
    return float(f[sel][i]), float(spec[sel][i])


def test_a_nan_command_is_a_divergence_with_cause_and_step():
    """kp = 1e300 makes the command non-finite at once. It used to be replaced by 0 V, and
    the rollout reported 'not diverged' with a 186 mm error; now it is cause 1 at its step,
    the state is frozen there and every metric stays finite."""
    r = simulate("arc1", "fast-p2p", 0.0, gains=ArcGains(kp=1e300), seed=1000, duration=1.0,
                 config=TRUTH)
    m, s = r.metrics, r.summary
    assert bool(m.diverged) and int(m.diverged_cause) == 1
    assert int(m.diverged_step) == 2  # measured: steps 0 and 1 give +-10 V, step 2 NaN
    assert s["diverged_cause_text"] == DIVERGED_CAUSES[1] == "non-finite valve command"
    for name, v in m._asdict().items():
        assert np.all(np.isfinite(np.asarray(v, dtype=float))), name
    # frozen: the state after the bad step is the state before it
    assert np.all(r.series["x"][2:] == r.series["x"][2])


def test_a_blown_up_integration_is_cause_2_or_3():
    """An oil 1000x stiffer than the paper's makes RK4 unstable: a non-finite or out-of-limits
    state (cause 2 or 3), not a command problem."""
    m = simulate("arc1", "fast-p2p", 0.0, params=PlantParams(beta_e=3e11), seed=3,
                 duration=1.0, config=TRUTH).metrics
    assert bool(m.diverged) and int(m.diverged_cause) in (2, 3)
    assert 0 <= int(m.diverged_step) < 1000


def test_stable_run_has_cause_0():
    m = simulate("arc1", "slow-p2p", 0.0, seed=1000, duration=1.0, config=TRUTH).metrics
    assert not bool(m.diverged) and int(m.diverged_cause) == 0 and int(m.diverged_step) == -1


def test_settled_errors_exclude_the_first_sample_noise():
    """Sample 0's error is the position noise the reference filter starts on (0.631 mm for
    seed 1000, whatever the gains); the settled metrics start at SETTLE_S and equal the
    recorded series' max/RMS from there; the raw max keeps sample 0."""
    r = simulate("arc1", "slow-p2p", 0.0, seed=1000, duration=1.0, config=TRUTH)
    e = r.series["x"] - r.series["x1d"]
    assert abs(e[0]) * 1e3 == pytest.approx(0.631, abs=0.001)
    k0 = int(round(SETTLE_S / 1e-3))
    m = r.metrics
    assert float(m.max_error) == pytest.approx(np.max(np.abs(e)), rel=1e-12)
    assert float(m.max_error) == pytest.approx(abs(e[0]), rel=1e-12)  # the floor dominates
    assert float(m.max_error_settled) == pytest.approx(np.max(np.abs(e[k0:])), rel=1e-12)
    assert float(m.rms_error_settled) == pytest.approx(np.sqrt(np.mean(e[k0:] ** 2)), rel=1e-9)
    assert float(m.max_error_settled) < 0.7 * float(m.max_error)  # 0.391 vs 0.631 mm
    # another gain set: the same first-sample error
    r2 = simulate("arc1", "slow-p2p", 0.0, gains=ArcGains(kp=10.0), seed=1000, duration=1.0,
                  config=TRUTH)
    assert (r2.series["x"] - r2.series["x1d"])[0] == e[0]


def test_hold_windows_stated_by_experiments_match_the_reference():
    """The experiments' stated windows equal the rollout's default (from the reference);
    the sine has none."""
    for name, expect in (("fast-p2p", 0.2 + 0.4 + 0.14 / 0.3 + 0.5), ("slow-p2p", 3.2)):
        exp = get_experiment(name)
        t0, t1 = exp.hold_window()
        assert t0 == pytest.approx(expect, abs=1e-9) and t1 == exp.duration
        d0, d1 = default_hold_window(jnp.asarray(exp.x_ref()), 1e-3)
        assert abs(float(d0) - t0) < 1e-3 and float(d1) == pytest.approx(t1)
    assert get_experiment("sine").hold_window() is None
    assert get_experiment("fast-p2p").hold_window(1.5) is None  # horizon ends before
    m = simulate("arc1", "sine", 45.0, seed=1000, duration=1.0, config=TRUTH).metrics
    assert int(m.hold_samples) == 0 and float(m.hold_u_std) == 0.0


@pytest.mark.parametrize("gains,payload,band", [(DEMO, 0.0, (11.0, 13.0)),
                                               (ArcGains(), 45.0, (6.0, 8.0))])
def test_hold_metrics_and_detector_agree_with_the_recorded_series(gains, payload, band):
    """Limit cycles at rest after fast-p2p's move (issue 9): the demo gains at 0 kg (about
    12 Hz) and the paper's at 45 kg (about 7 Hz). Over the hold window of the recorded
    series: the command std and pressure peak-to-peak are those of the carry to 1e-9; the
    detector's frequency is within 1 Hz of an FFT of the recorded command (measured: within
    0.1 Hz) and its amplitude within 25 %; the estimates bang their bounds."""
    r = simulate("arc1", "fast-p2p", payload, gains=gains, seed=1000, config=TRUTH)
    m, s = r.metrics, r.series
    t0, t1 = get_experiment("fast-p2p").hold_window()
    w = (s["t"] >= t0 - 1e-9) & (s["t"] < t1)
    assert int(m.hold_samples) == int(np.sum(w)) == 2433
    u = s["u_V"][w]
    assert float(m.hold_u_std) == pytest.approx(np.std(u), rel=1e-9)
    assert float(m.hold_p1_pp) == pytest.approx(np.ptp(s["p1"][w]), rel=1e-9)
    assert float(m.hold_p2_pp) == pytest.approx(np.ptp(s["p2"][w]), rel=1e-9)
    assert float(m.hold_u_std) > 1.0 and float(m.hold_p2_pp) > 1.5e6  # a real limit cycle
    # the detector averages over the two whole 1 s segments of the window
    f_ref, a_ref = _fft_peak(u[:2000])
    assert band[0] < f_ref < band[1]
    assert abs(float(m.hold_osc_hz) - f_ref) < 1.0
    assert float(m.hold_osc_amp) == pytest.approx(a_ref, rel=0.25)
    assert float(m.hold_osc_amp) > 10 * float(m.hold_osc_floor)
    assert float(m.hold_pinned_fraction) > 0.1  # measured 0.19 (paper, 45 kg), 0.59 (demo)


def test_a_quiet_hold_is_not_an_oscillation():
    """The paper's gains at 0 kg hold still (std 0.27 V): no line stands out of the floor."""
    m = simulate("arc1", "fast-p2p", 0.0, seed=1000, config=TRUTH).metrics
    assert float(m.hold_u_std) < 0.3
    assert float(m.hold_osc_amp) < 0.1 and float(m.hold_osc_amp) < 4 * float(m.hold_osc_floor)
    assert float(m.hold_pinned_fraction) == 0.0


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["amp", "hz", "noise_V", "offset"], meta_fields=["Ts"])
@dataclasses.dataclass(frozen=True)
class _ToneController:
    """A stand-in controller that ignores the plant and commands offset + A sin(2 pi f t) +
    white noise (from its own key): a known signal for the detector."""

    amp: float
    hz: float
    noise_V: float = 0.05
    offset: float = 0.3
    Ts: float = 1e-3

    @property
    def gains(self):
        return ArcGains(gamma=(0.0,) * 6)

    def init(self, y0):
        return (jnp.zeros(()), jax.random.PRNGKey(7))

    def reference_init(self, state, y0):
        return jnp.stack([y0[0], y0[1], jnp.zeros_like(y0[0])])

    def step(self, state, y, ref):
        k, key = state
        key, sub = jax.random.split(key)
        u = (self.offset + self.amp * jnp.sin(2 * jnp.pi * self.hz * k * self.Ts + 0.3)
             + self.noise_V * jax.random.normal(sub))
        return u, (k + 1.0, key), {}

    def estimates(self, state):
        return jnp.zeros(2)


@pytest.mark.parametrize("hz", [3.3, 7.25, 16.8])
def test_detector_on_a_known_tone(hz):
    """Offset 0.3 V + 0.5 V sine + 0.05 V white noise over a 2.5 s window: amplitude within
    10 %, frequency within 0.25 Hz (bins every 0.5 Hz, parabolic interpolation), and the
    mean removed (the offset leaks nothing); a window under 0.5 s gets no spectrum."""
    p = PlantParams()
    n = 3000  # one compile for every call of every parametrisation (the tone is traced)
    x_ref = jnp.full((n,), 0.15)
    s0 = plant.initial_state(p, x0=0.15)
    noise = jnp.zeros((n, 4))
    run = lambda amp, hold: rollout_jit(_ToneController(amp, hz), p, s0, x_ref, noise,
                                        record=False, hold=hold)[1]
    m = run(0.5, (0.5, 3.0))
    assert int(m.hold_samples) == 2500
    assert float(m.hold_osc_amp) == pytest.approx(0.5, rel=0.10)
    assert abs(float(m.hold_osc_hz) - hz) < 0.25
    assert float(m.hold_osc_amp) > 10 * float(m.hold_osc_floor)  # the line's sidelobes set it
    assert float(m.hold_u_std) == pytest.approx(np.sqrt(0.5**2 / 2 + 0.05**2), rel=0.05)
    quiet = run(0.0, (0.5, 3.0))
    assert float(quiet.hold_osc_amp) < 4 * float(quiet.hold_osc_floor)
    short = run(0.5, (0.5, 0.9))
    assert int(short.hold_samples) == 400 and float(short.hold_osc_amp) == 0.0
    assert OSC_FREQS_HZ[0] == 2.0 and OSC_FREQS_HZ[-1] == 20.0


@pytest.mark.parametrize("k0,n_hold,n_seg,L", [(123, 2500, 2, 1000), (40, 700, 1, 700),
                                               (0, 3000, 3, 1000), (2600, 400, 0, 1)])
def test_detector_power_equals_a_direct_welch_sum(k0, n_hold, n_seg, L):
    """The detector after the scan (``rollout._spectrum``) against numpy: whole segments of
    min(1 s, window) from the window's first sample, a partial last one dropped, each
    segment's mean removed, |DFT|^2 at the bins summed over segments; nothing under 0.5 s."""
    from hydroarc_jax.rollout import _spectrum

    rng = np.random.default_rng(5)
    n = 3000
    u = 0.4 + 0.7 * np.sin(2 * np.pi * 7.3 * np.arange(n) * 1e-3) + rng.normal(0, 0.2, n)
    power, nseg, L_got = jax.jit(_spectrum, static_argnums=3)(jnp.asarray(u), float(k0),
                                                             float(n_hold), 1e-3)
    assert float(nseg) == n_seg and float(L_got) == L
    ref = np.zeros(len(OSC_FREQS_HZ))
    m = np.arange(L)
    for j in range(n_seg):
        seg = u[k0 + j * L:k0 + (j + 1) * L]
        seg = seg - seg.mean()
        for i, f in enumerate(OSC_FREQS_HZ):
            ref[i] += abs(np.sum(seg * np.exp(-2j * np.pi * f * 1e-3 * m))) ** 2
    assert np.allclose(np.asarray(power), ref, rtol=1e-11, atol=1e-9 * max(ref.max(), 1.0))
