"""The closed-loop rollout: one ``lax.scan`` over control periods.

Per period: measure (noise row from the scan input), control (reference row from the scan
input), integrate the plant over Ts with RK4 sub-steps, update the running metrics. The carry
is four small arrays (plant state, sensor state, controller state, metric accumulators) plus
the divergence step. Metrics are accumulated in the carry, so a tuning loss needs no stacked
time series (``record=False``); ``record=True`` also returns the series for plots and CSV.

A step whose valve command is not finite, or whose new state is not finite or leaves physical
limits, marks the rollout diverged at that step and freezes the state there: every metric
stays finite, the flag, the step and the cause (:data:`DIVERGED_CAUSES`) are reported, and
nothing downstream sees a NaN. A non-finite command is never replaced by a harmless value.

Besides the whole-run metrics the carry accumulates:

- **settled tracking errors** (``max_error_settled``, ``rms_error_settled``): the errors from
  ``settle_s`` (default :data:`SETTLE_S` = 0.2 s) on. Lemma 2 starts the reference filter on
  the *measured* position, so sample 0's error is the position noise of that sample (0.631 mm
  for seed 1000, whatever the gains) and the raw ``max_error`` can never fall below it; the
  start-up transient that follows decays with the loop's time constant (about 1/kp, 50 ms
  for the paper's gains). 0.2 s is where the paper's trapezoids start moving, so the settled
  errors still see every move; the raw ones are kept.
- **hold-window statistics** over a standstill window ``hold = (t_start, t_end)`` (s; by
  default the final standstill of the reference: from :data:`HOLD_SETTLE_S` after ``x_ref``
  last changes to the end; empty for a reference that never stops, such as the sine): the
  command's standard deviation, the true chamber pressures' peak-to-peak, the share of
  (sample, adapted estimate) pairs at a projection bound, and an oscillation detector: the
  DFT of the command at :data:`OSC_FREQS_HZ` (2 .. 20 Hz every 0.5 Hz) over consecutive 1 s
  segments of the window (:data:`OSC_SEGMENT_S`; Welch averaging, each segment's mean
  removed), giving the dominant sinusoidal amplitude (V, peak), its frequency (parabolic
  interpolation between bins) and the median bin amplitude as the noise floor. A window
  shorter than one segment gets the statistics but no spectrum. The detector is not part of
  the per-step carry: the scan returns the command (one float per step) and
  :func:`_spectrum` runs once afterwards.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.ad_checkpoint import checkpoint_name
from jax.custom_derivatives import (CustomVJPPrimal, SymbolicZero,
                                    custom_vjp_primal_tree_values)

from . import plant, plant_adjoint, sensors
from .numerics import safe_sqrt
from .params import PlantParams, SensorParams
from .plant import P1, P2, V, X, XV, PlantConfig
from .reference import filter_sequence

RECORD_COLUMNS = (
    "t", "x", "v", "p1", "p2", "xv", "u_V", "x1d", "xLd", "theta1_hat", "theta2_hat", "v_meas",
)


class Metrics(NamedTuple):
    """Scalar results of one rollout (SI). Errors are x - x1d on the true position;
    ``*_ref`` errors are against the unfiltered xLd."""

    rms_error: jnp.ndarray
    max_error: jnp.ndarray
    final_error: jnp.ndarray
    rms_error_ref: jnp.ndarray
    max_error_ref: jnp.ndarray
    max_abs_u: jnp.ndarray
    saturation_fraction: jnp.ndarray
    p1_min: jnp.ndarray
    p1_max: jnp.ndarray
    p2_min: jnp.ndarray
    p2_max: jnp.ndarray
    diverged: jnp.ndarray
    diverged_step: jnp.ndarray  # -1 when the rollout stayed finite and within limits
    du_rms: jnp.ndarray = 0.0  # RMS of the command increments u_V[k] - u_V[k-1] (V): chatter
    # -- divergence cause, settled tracking, standstill (hold window); see the module doc --
    diverged_cause: jnp.ndarray = 0  # DIVERGED_CAUSES: 0 none, 1 command, 2 state, 3 limits
    max_error_settled: jnp.ndarray = 0.0  # max |x - x1d| from settle_s on (m)
    rms_error_settled: jnp.ndarray = 0.0  # RMS of x - x1d from settle_s on (m)
    hold_samples: jnp.ndarray = 0  # samples in the hold window (0: no window)
    hold_u_std: jnp.ndarray = 0.0  # standard deviation of u_V in the window (V)
    hold_p1_pp: jnp.ndarray = 0.0  # peak-to-peak of the true p1 in the window (Pa)
    hold_p2_pp: jnp.ndarray = 0.0  # peak-to-peak of the true p2 in the window (Pa)
    hold_osc_amp: jnp.ndarray = 0.0  # dominant 2-20 Hz sinusoidal amplitude of u_V (V, peak)
    hold_osc_hz: jnp.ndarray = 0.0  # its frequency (Hz; 0 without a spectrum)
    hold_osc_floor: jnp.ndarray = 0.0  # median bin amplitude: the noise floor (V)
    hold_pinned_fraction: jnp.ndarray = 0.0  # share of adapted estimates at a bound (-)


#: ``Metrics.diverged_cause`` codes.
DIVERGED_CAUSES = {0: "none", 1: "non-finite valve command", 2: "non-finite plant state",
                   3: "plant state outside physical limits"}

#: Start-up window excluded from the settled tracking errors (s).
SETTLE_S = 0.2
#: The default hold window starts this long after the reference stops moving (s).
HOLD_SETTLE_S = 0.5
#: Oscillation detector: bin frequencies (Hz) and the segment length (s) of its averaging.
OSC_FREQS_HZ = tuple(float(f) for f in np.arange(2.0, 20.0 + 1e-9, 0.5))
OSC_SEGMENT_S = 1.0
#: A window shorter than a segment is one segment; shorter than this, it gets no spectrum (s).
OSC_MIN_SEGMENT_S = 0.5


def default_hold_window(x_ref, Ts: float, settle_s: float = HOLD_SETTLE_S):
    """(t_start, t_end) of the final standstill of ``x_ref`` (traceable): from ``settle_s``
    after the last sample at which the reference changes, to the end. Empty (t_start >=
    t_end) when the reference moves until its last sample."""
    n = x_ref.shape[0]
    moving = jnp.abs(x_ref[1:] - x_ref[:-1]) > 0.0
    last = jnp.max(jnp.where(moving, jnp.arange(1, n), 0))
    return last * Ts + settle_s, n * Ts


def _spectrum(u, k_hold0, n_hold, Ts: float):
    """(power per bin summed over the segments, number of segments, segment length L) of the
    oscillation detector, from the recorded command ``u`` (n,) of the whole rollout.

    The window's samples are ``u[k_hold0 : k_hold0 + n_hold]`` (k_hold0, n_hold traced). Its
    consecutive whole segments of L = min(OSC_SEGMENT_S / Ts, n_hold) samples (none when L is
    under OSC_MIN_SEGMENT_S / Ts; a partial last segment is dropped) each get their mean
    removed and their DFT at :data:`OSC_FREQS_HZ`, one matrix product against a fixed
    cosine/sine basis. Run once after the scan: the per-step loop only records u."""
    n = u.shape[0]
    L0 = int(round(OSC_SEGMENT_S / Ts))
    nblk = max(n // L0, 1)  # at most this many segments (one when the window is short)
    W = nblk * L0
    L = jnp.minimum(float(L0), n_hold)
    seg_ok = L >= round(OSC_MIN_SEGMENT_S / Ts)
    L = jnp.where(seg_ok, L, 1.0)
    nseg = jnp.where(seg_ok, jnp.floor(n_hold / L), 0.0)
    # the window aligned to its first sample; the power of a segment's DFT does not depend
    # on where its phase starts, so one basis over 0..L0-1 serves every segment
    start = jnp.clip(k_hold0, 0.0, float(n)).astype(jnp.int32)
    xw = jax.lax.dynamic_slice(jnp.concatenate([u, jnp.zeros(W, u.dtype)]), (start,), (W,))
    # segments are L0 long, or one of L < L0: either way block i of L0 holds segment i only
    valid = (jnp.arange(W) < nseg * L).reshape(nblk, L0)
    xb = jnp.where(valid, xw.reshape(nblk, L0), 0.0)
    mean = jnp.sum(xb, axis=1, keepdims=True) / L
    xc = jnp.where(valid, xb - mean, 0.0)
    w = 2.0 * np.pi * np.asarray(OSC_FREQS_HZ) * Ts
    ph = np.arange(L0)[:, None] * w[None, :]
    basis = np.concatenate([np.cos(ph), np.sin(ph)], axis=1)  # (L0, 2 nb)
    y = jnp.dot(xc, basis, precision=jax.lax.Precision.HIGHEST)
    nb = len(OSC_FREQS_HZ)
    power = jnp.sum(y[:, :nb] ** 2 + y[:, nb:] ** 2, axis=0)
    return power, nseg, L


def _median(a):
    s = jnp.sort(a)
    k = a.shape[0]
    return s[k // 2] if k % 2 else 0.5 * (s[k // 2 - 1] + s[k // 2])


class _Acc(NamedTuple):
    """Whole-run accumulators, one scalar each (a tuple of scalars rather than one array
    updated with ``.at[i]``: the same arithmetic, but reverse mode then needs no scatter, pad
    or dynamic-update-slice kernels per step)."""

    se2: jnp.ndarray  # sum of e^2 (e = x - x1d)
    maxe: jnp.ndarray  # max |e|
    ser2: jnp.ndarray  # sum of e_ref^2 (e_ref = x - xLd)
    maxer: jnp.ndarray  # max |e_ref|
    maxu: jnp.ndarray  # max |u_V|
    nsat: jnp.ndarray  # samples with |u_V| at the limit
    p1min: jnp.ndarray
    p1max: jnp.ndarray
    p2min: jnp.ndarray
    p2max: jnp.ndarray
    laste: jnp.ndarray  # the last e
    du2: jnp.ndarray  # sum of (u_V[k] - u_V[k-1])^2
    uprev: jnp.ndarray  # the previous u_V


def _init_acc(s0):
    z = jnp.zeros(())
    return _Acc(z, z, z, z, z, z, s0[P1], s0[P1], s0[P2], s0[P2], z, z, z)


class _Hold(NamedTuple):
    """Settled-error and hold-window accumulators (the spectrum is computed after the scan
    from the recorded command, see :func:`_spectrum`)."""

    n: jnp.ndarray  # samples in the window
    su: jnp.ndarray  # sum of u_V over the window
    su2: jnp.ndarray  # sum of u_V^2
    p1min: jnp.ndarray
    p1max: jnp.ndarray
    p2min: jnp.ndarray
    p2max: jnp.ndarray
    pin: jnp.ndarray  # sum over the window of the share of estimates at a bound
    sse2: jnp.ndarray  # settled: sum of e^2
    smaxe: jnp.ndarray  # settled: max |e|
    sn: jnp.ndarray  # settled: samples


def _init_hold():
    big = jnp.inf
    return _Hold(*(jnp.asarray(v, dtype=float) for v in
                   (0.0, 0.0, 0.0, big, -big, big, -big, 0.0, 0.0, 0.0, 0.0)))


#: Horizons above this many steps are checkpointed in chunks (see :func:`rollout`).
TWO_LEVEL_CHECKPOINT_STEPS = 4096


def _checkpoint_chunk(n: int) -> int:
    """Chunk length for two-level checkpointing of an n-step scan: the divisor of n closest
    to sqrt(n), or 1 (one level) for short horizons or when n has no divisor near sqrt(n)."""
    if n <= TWO_LEVEL_CHECKPOINT_STEPS:
        return 1
    root = int(n**0.5)
    for d in range(root, max(root // 4, 1), -1):
        if n % d == 0:
            return d
    return 1


#: Name of the residuals the checkpointed scan body keeps (see :func:`_plant_step`).
_SAVED = "hydroarc_rollout_plant"


def _plant_step(s, u_V, Ts, truth: PlantParams, config: PlantConfig):
    """``plant.step`` (the same operations) for ``rollout(checkpoint=True)``.

    The checkpointed scan body keeps, besides its input carry, the state at the start of
    each RK4 sub-step and the new state (both named :data:`_SAVED`; 30 floats per scenario
    and period). Reverse mode then runs each sub-step's vjp (which recomputes that sub-step's
    four stages) straight from the stored sub-step states: the plant's forward integration of
    the period is not repeated in the backward pass, as it would be with a plain
    ``jax.checkpoint`` of the body."""
    u_c = jnp.clip(u_V, -truth.u_max, truth.u_max)
    dt = Ts / config.n_substeps
    c = _substeps(plant._unpack(s), u_c, truth, dt, config)
    new = jnp.stack(c)
    if config.valve_order == 0:
        new = new.at[XV].set(u_c)
    return checkpoint_name(new, _SAVED)


@partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def _substeps(c, u, truth, dt, config):
    """The RK4 sub-steps of one period on the state's components (as in ``plant.step``)."""
    sub = lambda cc, _: (plant._rk4_components(cc, u, dt, truth, config), None)
    return jax.lax.scan(sub, c, None, length=config.n_substeps)[0]


def _substeps_fwd(c, u, truth, dt, config):
    """Forward rule: the same sub-steps, keeping the state at the start of each one.

    The rule is defined with ``symbolic_zeros``: whether any truth-plant parameter is
    differentiated is recorded in the residuals' structure (an empty tuple when none is),
    so that the backward rule traces the parameters' vjp only when it is needed (the
    tuner: never; XLA would drop it from the compiled program anyway, but tracing and
    lowering it are not free)."""
    leaves = jax.tree_util.tree_leaves(truth, is_leaf=lambda x: isinstance(x, CustomVJPPrimal))
    perturbed = any(leaf.perturbed for leaf in leaves)
    c, u, truth = (custom_vjp_primal_tree_values(a) for a in (c, u, truth))
    sub = lambda cc, _: (plant._rk4_components(cc, u, dt, truth, config), cc)
    c_new, inputs = jax.lax.scan(sub, c, None, length=config.n_substeps)
    return c_new, (checkpoint_name(inputs, _SAVED), u, truth, ((),) if perturbed else ())


def _substeps_bwd(dt, config, res, ct):
    """Backward rule: the sub-steps' vjps in reverse order from the stored sub-step states
    (cotangents for the state, the command and the truth plant's parameters).

    The state and command cotangents come from the hand-written adjoint
    (:func:`hydroarc_jax.plant_adjoint.substep_vjp`: one compact set of formulas instead of
    XLA's transposed graph of the right-hand side; valve orders other than 0, 1, 2 use
    ``jax.vjp`` of the sub-step); the parameters' from ``jax.vjp`` of the sub-step with the
    state held, traced only when a parameter is differentiated (the tuner differentiates
    none)."""
    inputs, u, truth, perturbed = res
    ct = tuple(jnp.zeros(z.shape, z.dtype) if isinstance(z, SymbolicZero) else z for z in ct)
    hand = config.valve_order in (0, 1, 2)
    step = lambda cc, uu, tr: plant._rk4_components(cc, uu, dt, tr, config)
    zero_tr = jax.tree_util.tree_map(jnp.zeros_like, truth)

    # the parameters' cotangents are accumulated only when a parameter is differentiated
    # (the autodiff path always returns them); otherwise the loop carries none and the
    # result is zero
    with_tr = bool(perturbed) or not hand

    def back(carry, c_k):
        ct_c, ct_u = carry[:2]
        if hand:
            d_c, d_u = plant_adjoint.substep_vjp(c_k, u, dt, truth, config, ct_c)
            if with_tr:
                d_tr = jax.vjp(lambda tr: step(c_k, u, tr), truth)[1](ct_c)[0]
        else:
            d_c, d_u, d_tr = jax.vjp(step, c_k, u, truth)[1](ct_c)
        out = (d_c, ct_u + d_u)
        if with_tr:
            out += (jax.tree_util.tree_map(jnp.add, carry[2], d_tr),)
        return out, None

    init = (tuple(ct), jnp.zeros_like(u)) + ((zero_tr,) if with_tr else ())
    final, _ = jax.lax.scan(back, init, inputs, reverse=True)
    return final[0], final[1], final[2] if with_tr else zero_tr


_substeps.defvjp(_substeps_fwd, _substeps_bwd, symbolic_zeros=True)


def within_limits(state, params: PlantParams):
    """The rollout counts as diverged once the state leaves these physical limits."""
    ok = jnp.all(jnp.isfinite(state))
    ok &= (state[X] > -0.02) & (state[X] < params.stroke + 0.02)
    ok &= jnp.abs(state[V]) < 5.0
    ok &= (state[P1] < 5.0 * params.Ps) & (state[P2] < 5.0 * params.Ps)
    return ok


def _bounds_of(controller):
    """(lo, hi, active) of the two adapted estimates, or None (no projection: PID)."""
    g = getattr(controller, "gains", None)
    if g is None or not hasattr(g, "theta_min"):
        return None
    lo = jnp.asarray(g.theta_min, dtype=float)[:2]
    hi = jnp.asarray(g.theta_max, dtype=float)[:2]
    active = (jnp.asarray(g.gamma, dtype=float)[:2] > 0).astype(float)
    return lo, hi, active


def rollout(controller, truth: PlantParams, state0, x_ref, noise,
            sensor_params: SensorParams = SensorParams(), config: PlantConfig = PlantConfig(),
            record: bool = True, checkpoint: bool = False, hold=None,
            settle_s=SETTLE_S, spectrum: bool | None = None):
    """Simulate the closed loop.

    Args:
      controller: an ``ArcController`` or ``PidController`` (a pytree: gains are leaves).
      truth: the plant that is simulated (payload, perturbed parameters ...).
      state0: initial plant state, ``plant.initial_state(...)``.
      x_ref: (T,) desired trajectory xLd at the control samples.
      noise: (T, 4) standard normals for the sensors (zeros for exact measurements).
      record: also return the (T, len(RECORD_COLUMNS)) time series.
      checkpoint: wrap the scan body in ``jax.checkpoint`` so reverse-mode differentiation
        stores only the small carry per step and recomputes the step on the way back
        (memory O(T * carry) instead of O(T * every intermediate), about one extra forward).
        The checkpointed body also keeps the plant's sub-step states (:func:`_plant_step`),
        so the backward pass does not integrate the plant again. Same numbers as ``False``;
        forward-mode differentiation (jvp/jacfwd) needs ``False`` (a ``custom_vjp``
        inside).
      hold: (t_start, t_end) of the standstill window in seconds (traceable scalars, so a
        batch can give each scenario its own); None: :func:`default_hold_window` of x_ref.
        ``(inf, inf)`` turns the window off.
      settle_s: start-up window excluded from the settled errors (s, traceable).
      spectrum: run the oscillation detector (:func:`_spectrum`: the scan also returns the
        command, one float per step, and the detector runs once on it afterwards). None: on
        unless ``checkpoint`` (the gradient tuner gets the cheap hold statistics without it).

    Returns (series or None, Metrics). Pure; jit and vmap it (see :func:`rollout_jit`).
    """
    if checkpoint not in (False, True):
        raise ValueError(f"checkpoint must be True or False, not {checkpoint!r}")
    Ts = controller.Ts
    sp = sensor_params
    sens0 = sensors.init(state0, noise[0], sp)
    y0, _ = sensors.measure(sens0, state0, noise[0], sp, Ts)
    ctrl0 = controller.init(y0)
    refs = filter_sequence(controller.reference_init(ctrl0, y0), x_ref, controller.gains.wf, Ts)
    n = x_ref.shape[0]
    u_max = truth.u_max
    stored = bool(checkpoint)
    spectrum = (not checkpoint) if spectrum is None else bool(spectrum)
    if hold is None:
        hold = default_hold_window(x_ref, Ts)
    # first and one-past-last hold sample (float, so an infinite bound stays meaningful)
    k_hold0 = jnp.ceil(jnp.asarray(hold[0], dtype=float) / Ts - 1e-6)
    k_hold1 = jnp.ceil(jnp.asarray(hold[1], dtype=float) / Ts - 1e-6)
    k_settle = jnp.ceil(jnp.asarray(settle_s, dtype=float) / Ts - 1e-6)
    bounds = _bounds_of(controller)

    def body(carry, inp):
        s, sens, ctrl, acc, div_step, cause, hacc = carry
        k, ref, xld, nz = inp
        y, sens_new = sensors.measure(sens, s, nz, sp, Ts)
        u_raw, ctrl_new, _ = controller.step(ctrl, y, ref)
        u_ok = jnp.isfinite(u_raw)
        # the plant never sees a non-finite command (a NaN would reach the gradient through
        # the discarded branch); the step is flagged and frozen below instead
        u_V = jnp.where(u_ok, u_raw, 0.0)
        s_new = (_plant_step(s, u_V, Ts, truth, config) if stored
                 else plant.step(s, u_V, Ts, truth, config))

        # Divergence: flag the first bad step, record why, and freeze everything from there.
        cause_now = jnp.where(~u_ok, 1, jnp.where(~jnp.all(jnp.isfinite(s_new)), 2,
                                                  jnp.where(~within_limits(s_new, truth), 3, 0)))
        first = (div_step < 0) & (cause_now > 0)
        cause = jnp.where(first, cause_now, cause)
        div_step = jnp.where(first, k, div_step)
        bad = div_step >= 0
        s_new = jnp.where(bad, s, s_new)
        ctrl_new = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), ctrl, ctrl_new)

        e = s[X] - ref[0]
        e_ref = s[X] - xld
        du = u_V - acc.uprev
        acc = _Acc(
            se2=acc.se2 + e * e, maxe=jnp.maximum(acc.maxe, jnp.abs(e)),
            ser2=acc.ser2 + e_ref * e_ref, maxer=jnp.maximum(acc.maxer, jnp.abs(e_ref)),
            maxu=jnp.maximum(acc.maxu, jnp.abs(u_V)),
            nsat=acc.nsat + (jnp.abs(u_V) >= 0.999 * u_max).astype(float),
            p1min=jnp.minimum(acc.p1min, s_new[P1]), p1max=jnp.maximum(acc.p1max, s_new[P1]),
            p2min=jnp.minimum(acc.p2min, s_new[P2]), p2max=jnp.maximum(acc.p2max, s_new[P2]),
            laste=e, du2=acc.du2 + du * du, uprev=u_V)

        # settled tracking error
        kf = k.astype(float)
        st = (kf >= k_settle).astype(float)
        # hold window: command and pressure statistics, pinned estimates
        inh = (kf >= k_hold0) & (kf < k_hold1)
        h = inh.astype(float)
        big = jnp.inf
        pin = hacc.pin
        if bounds is not None:
            lo, hi, active = bounds
            th = controller.estimates(ctrl)
            tol = 1e-9 * (hi - lo)
            at = ((th <= lo + tol) | (th >= hi - tol)).astype(float) * active
            pin = pin + h * jnp.sum(at) / jnp.maximum(jnp.sum(active), 1.0)
        hacc = _Hold(
            n=hacc.n + h, su=hacc.su + h * u_V, su2=hacc.su2 + h * u_V * u_V,
            p1min=jnp.minimum(hacc.p1min, jnp.where(inh, s[P1], big)),
            p1max=jnp.maximum(hacc.p1max, jnp.where(inh, s[P1], -big)),
            p2min=jnp.minimum(hacc.p2min, jnp.where(inh, s[P2], big)),
            p2max=jnp.maximum(hacc.p2max, jnp.where(inh, s[P2], -big)),
            pin=pin, sse2=hacc.sse2 + st * e * e,
            smaxe=jnp.maximum(hacc.smaxe, st * jnp.abs(e)), sn=hacc.sn + st)

        row = None
        if record:
            th = controller.estimates(ctrl)
            row = jnp.stack([k * Ts, s[X], s[V], s[P1], s[P2], s[XV], u_V, ref[0], xld,
                             th[0], th[1], y[1]])
        # the detector's input: the command, one float per step (see _spectrum)
        return (s_new, sens_new, ctrl_new, acc, div_step, cause, hacc), (
            row, u_V if spectrum and not record else None)

    if stored:
        body = jax.checkpoint(body, prevent_cse=False,
                              policy=jax.checkpoint_policies.save_only_these_names(_SAVED))
    carry0 = (state0, sens0, ctrl0, _init_acc(state0), jnp.array(-1), jnp.array(0),
              _init_hold())
    steps = jnp.arange(n)
    inputs = (steps, refs, x_ref, noise)
    chunk = _checkpoint_chunk(n) if checkpoint and not record else 1
    if chunk > 1:
        # Two-level checkpointing for long horizons: reverse mode keeps one carry per chunk
        # of ``chunk`` steps plus one per step of the chunk being differentiated, instead of
        # one per step (16 s at batch 256: about 1 GB less), for one more forward pass.
        # Same operations in the same order, so the same numbers.
        split = lambda a: a.reshape((n // chunk, chunk) + a.shape[1:])
        run_chunk = jax.checkpoint(lambda c, xs: jax.lax.scan(body, c, xs), prevent_cse=False)
        carry, (series, u_rec) = jax.lax.scan(run_chunk, carry0,
                                              jax.tree_util.tree_map(split, inputs))
        u_rec = None if u_rec is None else u_rec.reshape(n)
    else:
        carry, (series, u_rec) = jax.lax.scan(body, carry0, inputs)
    acc, div_step, cause, hacc = carry[3:]
    if spectrum and record:
        u_rec = series[:, RECORD_COLUMNS.index("u_V")]
    n_hold = jnp.clip(jnp.minimum(k_hold1, n) - k_hold0, 0.0, n)
    spec = _spectrum(u_rec, k_hold0, n_hold, Ts) if spectrum else None
    metrics = Metrics(
        rms_error=safe_sqrt(acc.se2 / n, floor=1e-30),
        max_error=acc.maxe,
        final_error=jnp.abs(acc.laste),
        rms_error_ref=safe_sqrt(acc.ser2 / n, floor=1e-30),
        max_error_ref=acc.maxer,
        max_abs_u=acc.maxu,
        saturation_fraction=acc.nsat / n,
        p1_min=acc.p1min, p1_max=acc.p1max, p2_min=acc.p2min, p2_max=acc.p2max,
        diverged=div_step >= 0,
        diverged_step=div_step,
        du_rms=safe_sqrt(acc.du2 / n, floor=1e-30),
        diverged_cause=cause,
        max_error_settled=hacc.smaxe,
        rms_error_settled=safe_sqrt(hacc.sse2 / jnp.maximum(hacc.sn, 1.0), floor=1e-30),
        **_hold_metrics(hacc, spec),
    )
    return series, metrics


def _hold_metrics(hacc: _Hold, spec) -> dict:
    """The hold_* fields of Metrics from the accumulators and the detector's (power, number
    of segments, segment length), or None without a spectrum (all 0 for an empty window)."""
    nh = hacc.n
    has = nh > 0
    nsafe = jnp.maximum(nh, 1.0)
    mean = hacc.su / nsafe
    var = hacc.su2 / nsafe - mean * mean
    pp = lambda lo, hi: jnp.where(has, hi, 0.0) - jnp.where(has, lo, 0.0)
    out = {
        "hold_samples": nh.astype(int),
        "hold_u_std": jnp.where(has, safe_sqrt(var, floor=1e-30), 0.0),
        "hold_p1_pp": pp(hacc.p1min, hacc.p1max),
        "hold_p2_pp": pp(hacc.p2min, hacc.p2max),
        "hold_pinned_fraction": hacc.pin / nsafe,
    }
    if spec is not None:
        power, nseg, L = spec
        has_seg = nseg > 0
        L = jnp.where(has_seg, L, 1.0)
        amp = 2.0 * safe_sqrt(power / jnp.maximum(nseg, 1.0), floor=1e-30) / L
        b = jnp.argmax(amp)
        nb = amp.shape[0]
        a0 = amp[b]
        am = amp[jnp.maximum(b - 1, 0)]
        ap = amp[jnp.minimum(b + 1, nb - 1)]
        den = am - 2.0 * a0 + ap
        interior = (b > 0) & (b < nb - 1) & (den < 0)
        delta = jnp.where(interior, 0.5 * (am - ap) / jnp.where(interior, den, -1.0), 0.0)
        freqs = jnp.asarray(OSC_FREQS_HZ)
        df = OSC_FREQS_HZ[1] - OSC_FREQS_HZ[0]
        hz = freqs[b] + jnp.clip(delta, -0.5, 0.5) * df
        out["hold_osc_amp"] = jnp.where(has_seg, a0, 0.0)
        out["hold_osc_hz"] = jnp.where(has_seg, hz, 0.0)
        out["hold_osc_floor"] = jnp.where(has_seg, _median(amp), 0.0)
    else:
        z = jnp.zeros(())
        out.update(hold_osc_amp=z, hold_osc_hz=z, hold_osc_floor=z)
    return out


rollout_jit = jax.jit(rollout, static_argnames=("config", "record", "checkpoint", "spectrum"))
