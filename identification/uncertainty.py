"""Gauss-Newton uncertainty: covariance, standard errors, 95 % intervals, correlation, and
which parameters the data can identify at all.

At the least-squares optimum the covariance of the estimates is approximately
``s^2 (J^T J)^-1`` with ``s^2`` the residual variance per degree of freedom (the residuals are
already divided by the noise estimate, so ``s^2`` near 1 says that estimate and the model are
right). ``J^T J`` here is the reduced matrix with the segments' initial states eliminated, so
their uncertainty is accounted for. The inverse is taken in correlation form (the matrix
scaled by its diagonal) with an eigenvalue floor, so that a parameter the data do not touch
gets an infinite or huge standard error instead of a crash or a NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Two-sided 95 % normal quantile (the dof are in the tens of thousands).
Z95 = 1.959963984540054
#: 95 % quantile of chi-square with one degree of freedom (= Z95 ** 2).
CHI2_95 = Z95**2
#: A parameter whose relative standard error (log-parametrised ones) would exceed this is
#: not identifiable from the data; it is held at its initial value instead of being fitted
#: (an estimate +-20 % at 95 % is no estimate, and the linearised error is itself unreliable
#: that far from linear: a weakly determined beta_e lands several of its standard errors off).
MAX_REL_STD = 0.10
#: Above this relative standard error an estimate is reported but flagged as poorly determined.
WARN_REL_STD = 0.05
#: Pairs more correlated than this are reported (the data determine a combination of them).
WARN_CORRELATION = 0.95


def safe_inverse(info: np.ndarray, eig_floor: float = 1e-12) -> np.ndarray:
    """(J^T J)^-1 via the correlation form; zero-information directions give inf."""
    d = np.sqrt(np.clip(np.diag(info), 0.0, None))
    n = info.shape[0]
    out = np.full((n, n), np.inf)
    ok = d > 0
    if not np.any(ok):
        return out
    R = info[np.ix_(ok, ok)] / np.outer(d[ok], d[ok])
    w, V = np.linalg.eigh(0.5 * (R + R.T))
    w = np.maximum(w, eig_floor * max(1.0, float(w.max())))
    Rinv = (V / w) @ V.T
    sub = Rinv / np.outer(d[ok], d[ok])
    out[np.ix_(ok, ok)] = sub
    idx = np.nonzero(~ok)[0]
    for i in idx:  # keep the off-diagonal of a dead parameter at 0, its variance inf
        out[i, :] = 0.0
        out[:, i] = 0.0
        out[i, i] = np.inf
    return out


def relative_std(info, free, kinds, values, s2: float = 1.0) -> np.ndarray:
    """Standard error / |value| of each free parameter (theta-space information ``info``)."""
    free = np.asarray(free, bool)
    rel = np.zeros(len(free))
    if not np.any(free):
        return rel
    cov = safe_inverse(info[np.ix_(free, free)]) * s2
    sd = np.sqrt(np.diag(cov))
    j = 0
    for i in range(len(free)):
        if not free[i]:
            continue
        kind, scale = kinds[i]
        if kind == "log":
            rel[i] = sd[j]  # d log p = dp / p
        else:
            rel[i] = sd[j] * scale / max(abs(values[i]), scale)
        j += 1
    return rel


#: Which parameter to give up first when several are unresolved: the Stribeck pair is the
#: hardest to excite, then the optional extras; flow gains and Coulomb friction last.
DROP_ORDER = ("vs", "Fs", "valve_offset", "Cem1", "Cem2", "Ctm", "valve_zeta", "valve_hz", "beta_e", "b_v",
              "Fc", "kq2", "kq1")


def select_identifiable(info, free, kinds, values, names, max_rel: float = MAX_REL_STD):
    """Drop, one at a time, the parameters whose standard error (from the information at the
    starting point, unit noise) exceeds ``max_rel``; among several, the first in
    :data:`DROP_ORDER`. Removing one often rescues its partner (vs and Fs, Fs and b_v).
    Returns (new free mask, dropped {name: rel})."""
    free = np.asarray(free, bool).copy()
    dropped = {}
    rank = {n: i for i, n in enumerate(DROP_ORDER)}
    while np.any(free):
        rel = relative_std(info, free, kinds, values)
        over = [i for i in range(len(free)) if free[i] and not rel[i] <= max_rel]
        if not over:
            break
        i = min(over, key=lambda j: (rank.get(names[j], -1), -rel[j]))
        dropped[names[i]] = float(rel[i])
        free[i] = False
    return free, dropped


@dataclass
class Uncertainty:
    names: tuple  # the estimated (free) parameters
    values: np.ndarray
    std_errors: np.ndarray
    covariance: np.ndarray  # physical units
    correlation: np.ndarray
    s2: float
    dof: int
    method: str = "gauss-newton"
    quantile: float = Z95  # intervals are value +- quantile * std error
    variants: dict = field(default_factory=dict)  # {method: {name: std error}} for the record

    def intervals(self, z: float | None = None) -> dict:
        z = self.quantile if z is None else z
        return {n: (float(v - z * s), float(v + z * s))
                for n, v, s in zip(self.names, self.values, self.std_errors)}

    def warnings(self) -> list[str]:
        out = []
        for n, v, s in zip(self.names, self.values, self.std_errors):
            if not np.isfinite(s):
                out.append(f"{n}: the data carry no information on it (infinite standard error)")
            elif abs(v) > 0 and s / abs(v) > WARN_REL_STD:
                out.append(f"{n} is poorly determined: standard error {s / abs(v):.0%} of its value")
        k = len(self.names)
        for i in range(k):
            for j in range(i + 1, k):
                r = self.correlation[i, j]
                if np.isfinite(r) and abs(r) > WARN_CORRELATION:
                    out.append(f"{self.names[i]} and {self.names[j]} are strongly correlated "
                               f"({r:+.3f}): the data pin down a combination of them better than either")
        return out


def gauss_newton(info, free, dp_dtheta, values, names, cost: float, n_obs: int,
                 n_nuisance: int) -> Uncertainty:
    """Covariance of the free parameters in physical units, scaled by the residual variance."""
    free = np.asarray(free, bool)
    idx = np.nonzero(free)[0]
    dof = max(1, int(n_obs) - idx.size - int(n_nuisance))
    s2 = float(cost) / dof
    cov_t = safe_inverse(info[np.ix_(free, free)]) * s2
    D = np.asarray(dp_dtheta)[idx]
    with np.errstate(invalid="ignore"):
        cov = cov_t * np.outer(D, D)
        cov = np.where(np.isnan(cov), 0.0, cov)
        sd = np.sqrt(np.diag(cov))
        corr = cov / np.outer(sd, sd)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return Uncertainty(tuple(names[i] for i in idx), np.asarray(values)[idx], sd, cov, corr, s2, dof)


# -- robust covariance, held parameters, residual whiteness -----------------------------------

def reduced_segment_terms(blk):
    """Per-segment reduced score and information with the segment's own initial state
    eliminated: g_s = Jg^T r - B C^-1 Jl^T r and H_s = Jg^T Jg - B C^-1 B^T (theta space,
    every fitted parameter). sum_s H_s is the reduced information of the Gauss-Newton fit;
    at the optimum sum_s g_s = 0 over the free parameters."""
    B = np.asarray(blk.B)
    C = np.asarray(blk.C) + 1e-12 * np.eye(4)
    Cinv_Bt = np.linalg.solve(C, np.swapaxes(B, 1, 2))  # (S, 4, G)
    Cinv_c = np.linalg.solve(C, np.asarray(blk.c)[..., None])[..., 0]  # (S, 4)
    g = np.asarray(blk.a_seg) - np.einsum("sgk,sk->sg", B, Cinv_c)
    H = np.asarray(blk.A_seg) - np.einsum("sgk,skh->sgh", B, Cinv_Bt)
    return g, H


def _t_quantile(dof: int) -> float:
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, max(1, int(dof))))


def cluster_meat(scores, clusters) -> tuple[np.ndarray, int]:
    """sum over clusters of (sum of its scores)(...)^T, with the n/(n-1) small-sample factor.
    Returns (matrix, number of clusters)."""
    labels = np.unique(clusters)
    G = np.stack([scores[clusters == c].sum(0) for c in labels])
    n = labels.size
    M = G.T @ G * (n / max(1, n - 1))
    return M, n


def held_sensitivity(H, free, held):
    """d theta_free / d theta_held at the optimum: -H_ff^-1 H_fh (the refit's response to
    moving a held parameter)."""
    Hff = H[np.ix_(free, free)]
    Hfh = H[np.ix_(free, held)]
    return -safe_inverse(Hff) @ Hfh


def whiteness(resid, mask, log_index, names=("x", "p1", "p2"), lags: int = 20,
              log_names=None) -> dict:
    """Ljung-Box test of the weighted residuals per log and channel.

    ``resid`` (S, L, 3) are the residuals divided by the noise std, ``mask`` (S, L); the
    autocorrelation at lag k uses pairs inside one segment only (a segment restarts the
    simulation, so a pair across a boundary says nothing about the model). Under an exact
    model the residuals are the white sensor noise: Q ~ chi-square(lags). Returns
    {log: {channel: {"rho1", "Q", "p", "white"}}} and a summary.
    """
    from scipy.stats import chi2

    out = {}
    n_fail, n_all = 0, 0
    for li in np.unique(log_index):
        sel = log_index == li
        r, m = resid[sel], mask[sel].astype(bool)
        key = log_names[li] if log_names is not None else str(li)
        out[key] = {}
        for c, name in enumerate(names):
            rc = np.where(m, r[..., c], 0.0)
            cnt = m.sum()
            if cnt < 4 * lags:
                continue
            mean = rc.sum() / cnt
            z = np.where(m, rc - mean, 0.0)
            var = float((z * z).sum() / cnt)
            if not var > 0:
                continue
            rho = []
            for k in range(1, lags + 1):
                pairs = m[:, k:] & m[:, :-k]
                npairs = pairs.sum()
                rho.append(float((z[:, k:] * z[:, :-k] * pairs).sum() / max(1, npairs) / var))
            rho = np.array(rho)
            n = float(cnt)
            Q = float(n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1))))
            p = float(chi2.sf(Q, lags))
            white = bool(p > WHITENESS_P)
            out[key][name] = {"rho1": float(rho[0]), "Q": Q, "p": p, "white": white}
            n_all += 1
            n_fail += not white
    return {"per_log": out, "lags": lags, "p_threshold": WHITENESS_P, "failing": n_fail,
            "tested": n_all}


#: Ljung-Box p-value below which a (log, channel) residual counts as not white.
WHITENESS_P = 1e-3


def _physical_cov(cov_t, D):
    with np.errstate(invalid="ignore"):
        cov = cov_t * np.outer(D, D)
    return np.where(np.isnan(cov), 0.0, cov)


def _corr(cov):
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.sqrt(np.diag(cov))
        corr = cov / np.outer(sd, sd)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return sd, corr


def robust_uncertainty(blk, free, held, prior_var, dp_dtheta, values, names, cost: float,
                       n_obs: int, n_nuisance: int, log_index, method: str = "robust") -> Uncertainty:
    """Covariance of the free parameters (physical units) by ``method``:

    gauss-newton: s^2 H^-1 (exact model, white noise).
    segments: the cluster-robust sandwich H^-1 (sum_s g_s g_s^T) H^-1 over the fit's
      segments (any error correlation inside a segment, and any residual variance).
    logs: the same over logs (correlation across the segments of a log too), with a
      Student-t quantile on n_logs - 1 degrees of freedom.
    robust: per parameter the widest of the three intervals (the correlation matrix is the
      segment sandwich's).

    Held parameters (``held``, theta-space prior variances ``prior_var``) add their
    uncertainty through the refit's sensitivity -H_ff^-1 H_fh (first order), to every variant.
    """
    free = np.asarray(free, bool)
    held = np.asarray(held, bool) & ~free
    idx = np.nonzero(free)[0]
    dof = max(1, int(n_obs) - idx.size - int(n_nuisance))
    s2 = float(cost) / dof
    g, Hs = reduced_segment_terms(blk)
    H = Hs.sum(0)
    Hinv = safe_inverse(H[np.ix_(free, free)])
    gf = g[:, free]
    S = gf.shape[0]
    M_seg, _ = cluster_meat(gf, np.arange(S))
    M_log, n_logs = cluster_meat(gf, np.asarray(log_index))
    with np.errstate(invalid="ignore"):
        covs = {"gauss-newton": s2 * Hinv, "segments": Hinv @ M_seg @ Hinv,
                "logs": Hinv @ M_log @ Hinv}
    q = {"gauss-newton": Z95, "segments": Z95, "logs": _t_quantile(n_logs - 1) if n_logs > 1 else np.inf}
    if np.any(held):
        K = held_sensitivity(H, free, held)
        with np.errstate(invalid="ignore"):
            extra = K @ np.diag(np.asarray(prior_var)[held]) @ K.T
        extra = np.where(np.isfinite(extra), extra, 0.0)
        covs = {k: c + extra for k, c in covs.items()}
        held_sd = np.sqrt(np.diag(extra))
    else:
        held_sd = np.zeros(idx.size)
    D = np.asarray(dp_dtheta)[idx]
    phys = {k: _physical_cov(c, D) for k, c in covs.items()}
    sds = {k: _corr(c)[0] for k, c in phys.items()}
    sel_names = tuple(names[i] for i in idx)
    variants = {k: {n: float(s) for n, s in zip(sel_names, sd)} for k, sd in sds.items()}
    variants["quantiles"] = {k: float(v) for k, v in q.items()}
    variants["held_contribution"] = {n: float(s * abs(d)) for n, s, d in zip(sel_names, held_sd, D)}
    if method == "robust":
        # One log has no between-log spread to measure (its t quantile is infinite): the
        # widest of the other two, and the verdict says the logs variant was not available.
        kinds = ("gauss-newton", "segments", "logs") if n_logs > 1 else ("gauss-newton", "segments")
        half = np.max(np.stack([q[k] * sds[k] for k in kinds]), axis=0)
        sd = half / Z95
        _, corr = _corr(phys["segments"])
        cov = corr * np.outer(sd, sd)
        quant = Z95
    else:
        cov = phys[method]
        sd, corr = _corr(cov)
        quant = q[method]
    return Uncertainty(sel_names, np.asarray(values)[idx], sd, cov, corr, s2, dof, method,
                       float(quant), variants)
