"""Dynamic stage: output-error fit of the differentiable plant over multiple-shooting segments.

The core plant (``hydroarc_jax.plant.step``, the same RK4 and valve the simulator uses) is
driven by the logged valve command over each segment and its x, p1, p2 are compared with the
measurements, each channel divided by its noise std, so the residuals are white unit noise
when the model is right. Each segment starts from a measured state; its four initial values
(x, v, p1, p2) are estimated along with the plant parameters (a measured start carries the
sensor noise, and a fit that trusted it would be biased and overconfident). Short segments keep
the open-loop simulation close to the data (the cylinder integrates flow errors into position),
and all of them run at once: jit + vmap over the stacked segments of all logs.

Solver: Levenberg-Marquardt on the Gauss-Newton normal equations. Per segment the Jacobian with
respect to (global parameters, its own initial state) comes from ``jax.jacfwd`` (11 tangent
directions: cheaper than reverse mode for so few inputs, and no stored tape). The initial states
touch one segment each, so the normal matrix is block-arrow shaped and they are eliminated per
segment by the Schur complement (as in bundle adjustment): the solve is of the size of the
global parameters, whatever the number of segments. The same reduced matrix, at the optimum,
gives the Gauss-Newton covariance of the parameters with the initial states marginalised.

Global parameters are optimised as log(p / p_init) (positivity, and kq ~ 1e-8 next to
beta_e ~ 1e8 becomes one scale), offsets and leakages on a linear scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from hydroarc_jax import plant
from hydroarc_jax.params import PlantParams
from hydroarc_jax.plant import P1, P2, X, PlantConfig
from hydroarc_jax.valve import spool_derivative

from .segments import Segments

#: Parameters the dynamic stage can fit: (kind, scale). 'log' fits log(p / p_init); 'lin'
#: fits (p - p_init) / scale.
FITTABLE = {
    "kq1": ("log", 1.0), "kq2": ("log", 1.0), "beta_e": ("log", 1.0),
    "Fc": ("log", 1.0), "Fs": ("log", 1.0), "vs": ("log", 1.0), "b_v": ("log", 1.0),
    "valve_hz": ("log", 1.0), "valve_zeta": ("log", 1.0), "valve_offset": ("lin", 0.01),
    "Ctm": ("lin", 1e-12), "Cem1": ("lin", 1e-12), "Cem2": ("lin", 1e-12),
}
DEFAULT_FREE = ("kq1", "kq2", "beta_e", "Fc", "Fs", "vs", "b_v")
#: Scales of the per-segment initial-state corrections (x, v, p1, p2).
STATE_SCALE = np.array([1e-3, 1e-2, 1e5, 1e5])
#: Lower bounds of log-parametrised initial values (log(0) is not a starting point).
_FLOORS = {"Fc": 1.0, "Fs": 1.0, "vs": 1e-3, "b_v": 1.0}


class Blocks(NamedTuple):
    """Gauss-Newton blocks: J = [Jg | Jl_s] per segment s (global | initial state)."""

    A: jnp.ndarray  # (G, G)  sum_s Jg^T Jg
    a: jnp.ndarray  # (G,)    sum_s Jg^T r
    B: jnp.ndarray  # (S, G, 4)  Jg^T Jl
    C: jnp.ndarray  # (S, 4, 4)  Jl^T Jl
    c: jnp.ndarray  # (S, 4)     Jl^T r
    cost: jnp.ndarray  # sum r^2
    a_seg: jnp.ndarray  # (S, G)  Jg^T r per segment (the scores of the robust covariance)
    A_seg: jnp.ndarray  # (S, G, G)  Jg^T Jg per segment


@dataclass(frozen=True)
class FitSpec:
    """The static structure of a fit (hashable: a change retraces, values do not)."""

    names: tuple
    Ts: float
    config: PlantConfig = PlantConfig()

    @property
    def kinds(self):
        return tuple(FITTABLE[n] for n in self.names)


class FitData(NamedTuple):
    """The traced inputs of a fit: base plant, initial values, noise std, the segments. Passed
    as arguments (not closed over) so a second fit of the same shapes reuses the compilation."""

    base: PlantParams
    p_init: jnp.ndarray  # (G,) values at theta = 0
    sigma: jnp.ndarray  # (3,) noise std of x, p1, p2
    segs: Segments


@dataclass(frozen=True)
class FitProblem:
    """One fit: which parameters, the base plant, the segments."""

    names: tuple
    base: PlantParams
    p_init: np.ndarray
    segs: Segments
    sigma: np.ndarray  # (3,) noise std of x, p1, p2
    Ts: float
    config: PlantConfig = PlantConfig()

    @property
    def spec(self) -> FitSpec:
        return FitSpec(tuple(self.names), float(self.Ts), self.config)

    @property
    def kinds(self):
        return self.spec.kinds

    def data(self) -> FitData:
        base = self.base.map_numeric(lambda v: jnp.asarray(v, dtype=float))
        return FitData(base, jnp.asarray(self.p_init, dtype=float),
                       jnp.asarray(self.sigma, dtype=float), Segments(*(jnp.asarray(a) for a in self.segs)))


def initial_values(names, params: PlantParams) -> np.ndarray:
    vals = []
    for n in names:
        v = float(getattr(params, n))
        if FITTABLE[n][0] == "log":
            v = max(v, _FLOORS.get(n, 1e-300))
        vals.append(v)
    return np.array(vals)


def unpack(theta, p_init, spec: FitSpec) -> dict:
    """theta -> {name: physical value}."""
    out = {}
    for i, (n, (kind, scale)) in enumerate(zip(spec.names, spec.kinds)):
        if kind == "log":
            out[n] = p_init[i] * jnp.exp(theta[i])
        else:
            out[n] = p_init[i] + scale * theta[i]
    return out


def physical_values(theta, prob: FitProblem) -> dict:
    return {k: float(v) for k, v in unpack(np.asarray(theta), np.asarray(prob.p_init), prob.spec).items()}


def physical_jacobian(theta, prob: FitProblem) -> np.ndarray:
    """d p / d theta (diagonal), for turning covariances into physical units."""
    d = []
    for i, (kind, scale) in enumerate(prob.kinds):
        d.append(prob.p_init[i] * np.exp(theta[i]) if kind == "log" else scale)
    return np.array(d)


def _spool_warmup(u_pre, params: PlantParams, Ts, config: PlantConfig):
    """Spool state (xv, xv') at the segment start: the valve alone, from rest at u_pre[0],
    with the plant's own RK4 sub-steps (so it matches what plant.step would have done)."""
    if config.valve_order == 0:
        return u_pre[-1], jnp.zeros(())
    dt = Ts / config.n_substeps
    u_pre = jnp.clip(u_pre, -params.u_max, params.u_max)

    def f(s, u):
        return jnp.stack(spool_derivative(u, s[0], s[1], params, config.valve_order))

    def sample(s, u):
        for _ in range(config.n_substeps):
            k1 = f(s, u)
            k2 = f(s + 0.5 * dt * k1, u)
            k3 = f(s + 0.5 * dt * k2, u)
            k4 = f(s + dt * k3, u)
            s = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return s, None

    s, _ = jax.lax.scan(sample, jnp.stack([u_pre[0], jnp.zeros(())]), u_pre)
    return s[0], s[1]


def simulate_segment(params: PlantParams, state0, u, u_pre, Ts, config: PlantConfig):
    """Predicted (L, 3) x, p1, p2 of one segment from ``state0`` = (x, v, p1, p2)."""
    xv0, xvd0 = _spool_warmup(u_pre, params, Ts, config)
    s0 = jnp.concatenate([state0, jnp.stack([xv0, xvd0])])

    def body(s, uk):
        return plant.step(s, uk, Ts, params, config), s

    _, states = jax.lax.scan(body, s0, u)
    return states[:, jnp.array([X, P1, P2])]


def segment_params(theta, data: FitData, spec: FitSpec, seg) -> PlantParams:
    return data.base._replace(**unpack(theta, data.p_init, spec), payload_kg=seg.payload_kg,
                              Ps=seg.Ps, Pr=seg.Pr)


def _predict_one(theta, delta, seg, data: FitData, spec: FitSpec):
    p = segment_params(theta, data, spec, seg)
    state0 = seg.state0 + jnp.asarray(STATE_SCALE) * delta
    return simulate_segment(p, state0, seg.u, seg.u_pre, spec.Ts, spec.config)


def _residual(theta, delta, seg, data: FitData, spec: FitSpec):
    """Weighted residuals (L*3,) of one segment; ``seg`` is one row of Segments."""
    pred = _predict_one(theta, delta, seg, data, spec)
    r = (pred - seg.meas) / data.sigma * seg.mask[:, None]
    return r.reshape(-1)


@partial(jax.jit, static_argnames=("spec",))
def gauss_newton_blocks(theta, deltas, data: FitData, spec: FitSpec) -> Blocks:
    """Per-segment forward-mode Jacobians, reduced to the blocks of J^T J and J^T r."""
    res = partial(_residual, data=data, spec=spec)

    def one(delta, seg):
        r = res(theta, delta, seg)
        Jg, Jl = jax.jacfwd(res, argnums=(0, 1))(theta, delta, seg)
        return Jg.T @ Jg, Jg.T @ r, Jg.T @ Jl, Jl.T @ Jl, Jl.T @ r, r @ r

    A, a, B, C, c, cost = jax.vmap(one)(deltas, data.segs)
    return Blocks(A.sum(0), a.sum(0), B, C, c, cost.sum(), a, A)


@partial(jax.jit, static_argnames=("spec",))
def predict_segments(theta, deltas, data: FitData, spec: FitSpec):
    """(S, L, 3) simulated x, p1, p2 of all segments (vmapped)."""
    return jax.vmap(lambda d, s: _predict_one(theta, d, s, data, spec))(deltas, data.segs)


class Solver:
    """The fit's two compiled functions bound to one problem: the stacked predictions (cost,
    report and validation are computed from them in numpy) and the Gauss-Newton blocks."""

    def __init__(self, prob: FitProblem):
        self.prob = prob
        self.spec = prob.spec
        self.data = prob.data()

    def blocks(self, theta, deltas) -> Blocks:
        return gauss_newton_blocks(jnp.asarray(theta), jnp.asarray(deltas), self.data, self.spec)

    def predict(self, theta, deltas) -> np.ndarray:
        """(S, L, 3) simulated x, p1, p2 of every segment."""
        return np.asarray(predict_segments(jnp.asarray(theta), jnp.asarray(deltas), self.data, self.spec))

    def residuals(self, theta, deltas) -> np.ndarray:
        """(S, L, 3) weighted residuals, zero on padding."""
        segs = self.prob.segs
        with np.errstate(invalid="ignore", over="ignore"):
            return (self.predict(theta, deltas) - segs.meas) / self.prob.sigma * segs.mask[..., None]

    def segment_costs(self, theta, deltas) -> np.ndarray:
        r = self.residuals(theta, deltas)
        with np.errstate(invalid="ignore", over="ignore"):
            return np.sum(r * r, axis=(1, 2))

    def cost(self, theta, deltas) -> float:
        c = self.segment_costs(theta, deltas)
        return float(c.sum()) if np.all(np.isfinite(c)) else float("inf")


@jax.jit
def _reduced(blk: Blocks, lam, free):
    """Schur complement of the damped normal equations on the global parameters.

    Marquardt damping: lam times the diagonal of J^T J (scale invariant). Fixed parameters
    (free = 0) get an identity row so their step is exactly 0.
    """
    C = blk.C + lam * jax.vmap(jnp.diag)(jax.vmap(jnp.diag)(blk.C)) + 1e-12 * jnp.eye(4)
    Cinv_Bt = jnp.linalg.solve(C, jnp.swapaxes(blk.B, 1, 2))  # (S, 4, G)
    Cinv_c = jnp.linalg.solve(C, blk.c[..., None])[..., 0]  # (S, 4)
    S = blk.A + lam * jnp.diag(jnp.diag(blk.A)) - jnp.einsum("sgk,skh->gh", blk.B, Cinv_Bt)
    g = blk.a - jnp.einsum("sgk,sk->g", blk.B, Cinv_c)
    m = free.astype(float)
    S = S * m[:, None] * m[None, :] + jnp.diag(1.0 - m)
    g = g * m
    return S, g, Cinv_Bt, Cinv_c


@jax.jit
def _lm_step(blk: Blocks, lam, free):
    S, g, Cinv_Bt, Cinv_c = _reduced(blk, lam, free)
    dg = -jnp.linalg.solve(S, g)
    dl = -(Cinv_c + jnp.einsum("skg,g->sk", Cinv_Bt, dg))
    # Predicted decrease of the Gauss-Newton model (for the gain ratio).
    pred = -(2.0 * (blk.a @ dg + jnp.sum(blk.c * dl))
             + dg @ blk.A @ dg + 2.0 * jnp.einsum("g,sgk,sk->", dg, blk.B, dl)
             + jnp.einsum("sk,skl,sl->", dl, blk.C, dl))
    return dg, dl, pred


def reduced_information(blk: Blocks, free) -> np.ndarray:
    """J^T J of the global parameters with the initial states eliminated (no damping)."""
    S, _, _, _ = _reduced(blk, 0.0, jnp.asarray(free))
    return np.asarray(S)


@dataclass
class LMResult:
    theta: np.ndarray
    deltas: np.ndarray
    cost: float
    iterations: int
    converged: bool
    history: list = field(default_factory=list)  # (iteration, cost, lambda)
    failure: str | None = None


def levenberg_marquardt(solver: Solver, theta0, free, max_iter: int = 40, ftol: float = 1e-2,
                        progress: Callable | None = None, max_log_step: float = 0.5,
                        initial_deltas=None) -> LMResult:
    """Minimise the sum of squared residuals. ``progress(it, cost, lam)`` after each
    iteration (the CLI's tqdm bar). A non-finite cost at the start is a failure (reported,
    not raised); a non-finite trial step is rejected like any step that does not descend.

    A step that changes a log-parametrised value by more than ``max_log_step`` (a factor
    e^0.5 = 1.65) is not tried; the damping grows instead.

    Stops when an iteration lowers the cost by less than ``ftol``: the residuals are in units
    of the noise, so the cost is a chi-square, and a change of 0.01 in it moves no estimate
    by more than a small fraction of its standard error.
    """
    S = solver.prob.segs.u.shape[0]
    theta = np.asarray(theta0, float)
    deltas = np.zeros((S, 4)) if initial_deltas is None else np.asarray(initial_deltas, float)
    free = jnp.asarray(free)
    cost = solver.cost(theta, deltas)
    hist = [(0, cost, float("nan"))]
    if progress:
        progress(0, cost, float("nan"))
    if not np.isfinite(cost):
        bad = np.nonzero(~np.isfinite(solver.segment_costs(theta, deltas)))[0]
        return LMResult(theta, deltas, cost, 0, False, hist,
                        failure=f"the simulation from the static estimates is not finite in "
                        f"{bad.size} of {S} segments (first: segment {int(bad[0])})")
    lam, nu = 1e-3, 2.0
    is_log = np.array([k == "log" for k, _ in solver.prob.kinds])
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        blk = solver.blocks(theta, deltas)
        if not np.isfinite(float(blk.cost)) or not np.all(np.isfinite(np.asarray(blk.A))):
            return LMResult(theta, deltas, cost, it, False, hist,
                            failure=f"non-finite Jacobian at iteration {it}")
        accepted = False
        for _ in range(30):
            dg, dl, pred = (np.asarray(a) for a in _lm_step(blk, lam, free))
            if np.max(np.abs(dg[is_log]), initial=0.0) > max_log_step:
                # Trust region on the log-parameters: a Gauss-Newton step far outside the
                # linear range (vs x 100, say) can land in another basin where the friction
                # terms trade places; more damping instead.
                lam *= nu
                nu *= 2.0
                continue
            new_cost = solver.cost(theta + dg, deltas + dl)
            if np.isfinite(new_cost) and new_cost < cost:
                rho = (cost - new_cost) / max(float(pred), 1e-300)
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                accepted = True
                break
            lam *= nu
            nu *= 2.0
        if not accepted:
            converged = True  # no descent direction left at any damping: a minimum
            hist.append((it, cost, lam))
            if progress:
                progress(it, cost, lam)
            break
        decrease = cost - new_cost
        theta, deltas, cost = theta + dg, deltas + dl, new_cost
        hist.append((it, cost, lam))
        if progress:
            progress(it, cost, lam)
        if decrease < ftol:
            converged = True
            break
    return LMResult(theta, deltas, cost, it, converged, hist)


def predict(params: PlantParams, segs: Segments, Ts: float, config: PlantConfig = PlantConfig(),
            deltas=None) -> np.ndarray:
    """(S, L, 3) x, p1, p2 of every segment simulated with ``params`` (payload and supply per
    segment from ``segs``) from its measured start state plus ``deltas`` (S, 4) x STATE_SCALE.
    Nothing is fitted: the held-out prediction and the report's curves."""
    S = segs.u.shape[0]
    deltas = np.zeros((S, 4)) if deltas is None else np.asarray(deltas, float)
    data = FitData(params.map_numeric(lambda v: jnp.asarray(v, dtype=float)), jnp.zeros(0),
                   jnp.ones(3), Segments(*(jnp.asarray(a) for a in segs)))
    return np.asarray(predict_segments(jnp.zeros(0), jnp.asarray(deltas), data,
                                       FitSpec((), float(Ts), config)))
