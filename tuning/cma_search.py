"""CMA-ES (pycma, the ``cma`` package) with pycma's own constraint handling, batched.

K independent searches run in lock step (K = 1 for ``hydroarc tune --method cma``, K > 1
for the Pareto front, each with its own limits row). Every generation, each search asks
pycma for ``popsize`` solutions; all ``K x popsize`` gain vectors are evaluated as *one*
vmapped, device-sharded batch (:meth:`tuning.problem.TuningProblem.evaluate`), and each
search is told its rows through ``cma.ConstrainedFitnessAL`` (an augmented Lagrangian whose
multipliers pycma adapts; ``g <= 0`` feasible). The search space is the log-gain box of
:class:`tuning.gain_space.GainSpace` (pycma's ``bounds`` option).

Exact resume, by replay: a search is a deterministic function of its seed and of the values
it is told. The checkpoint (ours, JSON, versioned) stores, per generation, the asked
solutions and the objective and constraint values; on resume each ES is re-created from its
seed and the stored generations are replayed through ask/tell without evaluating anything
(the asked solutions are compared with the stored ones bit for bit, so a different pycma
that samples differently is refused instead of silently diverging). No pycma object is
pickled. pycma draws from numpy's global generator; every search gets its own generator
state, swapped in around its calls, so other users of ``np.random`` in the process do not
change the run, and the run does not change theirs.

The result of each search is its best *evaluated* point, feasible first
(:func:`tuning.constraints.better`): the feasible point of lowest objective, or, if no
evaluated point was feasible, the one with the smallest largest violation.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .constraints import better, violation

CMA_SECTION = "cma"


def _require_cma():
    try:
        import cma  # noqa: F401
    except ImportError as e:  # pragma: no cover - cma is a dependency
        raise ImportError("--method cma needs pycma: pip install 'cma>=3.3'") from e
    return cma


@contextlib.contextmanager
def _no_cma_files(cma):
    """pycma's augmented Lagrangian creates its file loggers in its constructor, before
    ``logging=False`` can switch them off, and each creates ``./outcmaes/`` in the working
    folder (outside the run's output folder and its manifest): build it with pycma's own
    silent logger (``cma.logger.LoggerDummy``, the switch pycma's source names for this)."""
    handler = cma.constraints_handler
    saved = handler._Logger
    handler._Logger = cma.logger.LoggerDummy
    try:
        yield
    finally:
        handler._Logger = saved


@contextlib.contextmanager
def _rng(holder: dict):
    """Run with ``holder['state']`` as numpy's global generator state, then store it back
    and restore the caller's."""
    outer = np.random.get_state()
    np.random.set_state(holder["state"])
    try:
        yield
    finally:
        holder["state"] = np.random.get_state()
        np.random.set_state(outer)


@dataclass
class _Search:
    es: object
    cfun: object
    rng: dict
    table: dict  # x.tobytes() -> (f, g) of the generation being told
    best_theta: np.ndarray
    best_f: float = math.inf
    best_v: float | None = None
    best_gen: int = -1
    best_g: np.ndarray | None = None


def coordinate_stds(lo, hi) -> list:
    """Initial step of each coordinate relative to sigma0, from the search box ``lo``..``hi``
    (log-gains): proportional to the box width (an adaptation rate's box spans 7 decades, a
    feedback gain's 2.5), normalised by the median width and clipped to [0.5, 3]."""
    w = np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float)
    return np.clip(w / np.median(w), 0.5, 3.0).tolist()


def _new_search(cma, theta0, lo, hi, sigma0, popsize, seed, stds=None) -> _Search:
    holder = {"state": np.random.RandomState(int(seed)).get_state()}
    table: dict = {}
    opts = {"seed": int(seed), "popsize": int(popsize), "bounds": [list(lo), list(hi)],
            "verbose": -9, "verb_disp": 0, "verb_log": 0, "verb_time": False,
            "tolfun": 0, "tolfunhist": 0, "tolflatfitness": 10**9, "tolx": 0,
            "tolstagnation": 10**9, "maxiter": 10**9}
    if stds is not None:
        opts["CMA_stds"] = list(stds)
    with _rng(holder), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        es = cma.CMAEvolutionStrategy(list(np.asarray(theta0, dtype=float)), float(sigma0),
                                      opts)
        cfun = cma.ConstrainedFitnessAL(lambda x: table[np.asarray(x, dtype=float).tobytes()][0],
                                        lambda x: list(table[np.asarray(x, dtype=float).tobytes()][1]),
                                        dimension=len(theta0), logging=False)
        with _no_cma_files(cma):
            cfun.al  # built now, without the file loggers (it would be built on first use)
    return _Search(es, cfun, holder, table, np.asarray(theta0, dtype=float))


@dataclass
class CMAResult:
    best_theta: list  # per search (K,)
    best_f: list
    best_v: list
    best_generation: list  # -1: the start (``start`` given) was never beaten
    history: list  # one row per generation and search
    generations: int
    evaluations: int
    best_g: list = None  # per search: the constraint vector of its best point


def cma_search(evaluate: Callable, theta0, lo, hi, *, generations: int, popsize: int = 12,
               sigma0: float = 0.3, seed: int = 1, scale_rows=None, checkpoint=None,
               checkpoint_every: int = 5, progress: bool = False, desc: str = "cma",
               callback: Callable | None = None, describe: Callable | None = None,
               section: str = CMA_SECTION, stds=None, start=None) -> CMAResult:
    """Run K = len(scale_rows) searches (1 when None) for ``generations`` generations.

    ``evaluate(thetas (R, d), scale_rows (R, m)) -> {'f': (R,), 'g': (R, m), 'diverged':
    (R,), ...}`` evaluates R gain vectors in one batch. Search k starts at ``theta0`` with
    seed ``seed + k``; ``stds``: per-coordinate multipliers of ``sigma0`` (pycma's
    ``CMA_stds``; :func:`coordinate_stds` scales them by the box widths). ``checkpoint``: a :class:`tuning.tune.Checkpointer` (or None); its
    section ``section`` holds the replay record. ``callback(row)`` after each new (not
    replayed) generation, with the row of search 0 (the checkpoint of that generation
    already written). ``start``: ``(f, g)`` of ``theta0`` when the caller has evaluated it
    (every search then counts the start as its generation -1 point: its best, the progress
    bar's ``best`` and the returned point are never worse than the start, feasible first)."""
    cma = _require_cma()
    describe = describe or (lambda th: {})
    theta0 = np.asarray(theta0, dtype=float)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    K = 1 if scale_rows is None else int(np.asarray(scale_rows).shape[0])
    searches = [_new_search(cma, theta0, lo, hi, sigma0, popsize, seed + k, stds)
                for k in range(K)]
    if start is not None:
        f0, g0 = float(start[0]), np.asarray(start[1], dtype=float)
        for s in searches:
            s.best_f, s.best_v, s.best_g = f0, violation(g0), g0
    records = []
    if checkpoint is not None and checkpoint.resuming:
        sec = checkpoint.section(section)
        if sec is None:
            raise ValueError("the checkpoint holds no CMA-ES record to resume")
        if sec.get("pycma") != cma.__version__:
            raise ValueError(f"the checkpoint was written with pycma {sec.get('pycma')}, this "
                             f"is pycma {cma.__version__}: its replay would not be exact")
        records = list(sec["records"])
    history: list[dict] = []
    evaluations = 0

    def save(done):
        if checkpoint is not None:
            checkpoint.save(section, {"pycma": cma.__version__, "generation": done,
                                      "K": K, "popsize": int(popsize), "records": records})

    bar = None
    start = min(len(records), generations)
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=generations, initial=start, desc=desc, unit="gen", dynamic_ncols=True)
    try:
        for gen in range(generations):
            replay = gen < len(records)
            X = []
            for s in searches:
                with _rng(s.rng):
                    X.append(np.asarray(s.es.ask(), dtype=float))
            if replay:
                rec = records[gen]
                for k, x in enumerate(X):
                    if not np.array_equal(x, np.asarray(rec["X"][k], dtype=float)):
                        raise ValueError(
                            f"checkpoint replay differs at generation {gen} (search {k}): the "
                            "checkpoint was not written by this search (seed, bounds, settings)")
                F = np.asarray(rec["f"], dtype=float)
                G = np.asarray(rec["g"], dtype=float)
                D = np.asarray(rec["diverged"], dtype=float)
            else:
                flat = np.concatenate(X)
                rows = (None if scale_rows is None else
                        np.repeat(np.asarray(scale_rows, dtype=float), popsize, axis=0))
                ev = evaluate(flat, rows)
                evaluations += flat.shape[0]
                F = np.asarray(ev["f"], dtype=float).reshape(K, popsize)
                G = np.asarray(ev["g"], dtype=float).reshape(K, popsize, -1)
                D = np.asarray(ev["diverged"], dtype=float).reshape(K, popsize)
                records.append({"X": [x.tolist() for x in X], "f": F.tolist(), "g": G.tolist(),
                                "diverged": D.tolist()})
            rows_out = []
            for k, s in enumerate(searches):
                s.table.clear()
                for i in range(popsize):
                    s.table[X[k][i].tobytes()] = (float(F[k, i]), G[k, i])
                    v = violation(G[k, i])
                    if better(F[k, i], v, s.best_f, s.best_v):
                        s.best_f, s.best_v, s.best_theta, s.best_gen, s.best_g = (
                            float(F[k, i]), v, X[k][i].copy(), gen, np.array(G[k, i]))
                with _rng(s.rng), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    s.es.tell(list(X[k]), [s.cfun(x) for x in X[k]])
                    s.cfun.update(s.es)
                viol = [violation(G[k, i]) for i in range(popsize)]
                feas = [F[k, i] for i in range(popsize) if viol[i] <= 0]
                row = {"iteration": gen, "search": k, "loss": float(np.min(F[k])),
                       "mean_loss": float(np.mean(F[k])),
                       "best_feasible_loss": float(min(feas)) if feas else float("nan"),
                       "best_loss": s.best_f, "best_violation": float(s.best_v),
                       "feasible_share": float(np.mean(np.asarray(viol) <= 0)),
                       "min_violation": float(np.min(viol)),
                       "diverged_fraction": float(np.mean(D[k])),
                       "sigma": float(s.es.sigma), **describe(s.best_theta)}
                rows_out.append(row)
            history.extend(rows_out)
            done = gen + 1
            if not replay:
                if done % checkpoint_every == 0 or done == generations:
                    save(done)
                if bar is not None:
                    r = rows_out[0]
                    bar.set_postfix(best=f"{r['best_loss']:.4g}", viol=f"{r['best_violation']:.2g}",
                                    feas=f"{r['feasible_share']:.2f}")
                    bar.update(1)
                if callback is not None:
                    callback(rows_out[0])
    finally:
        if bar is not None:
            bar.close()
    return CMAResult([s.best_theta for s in searches], [s.best_f for s in searches],
                     [s.best_v for s in searches], [s.best_gen for s in searches], history,
                     generations, evaluations, [s.best_g for s in searches])


__all__ = ["cma_search", "CMAResult", "CMA_SECTION"]
