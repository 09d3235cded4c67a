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

from dataclasses import dataclass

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
DROP_ORDER = ("vs", "Fs", "valve_offset", "Cem1", "Cem2", "Ctm", "valve_hz", "beta_e", "b_v",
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

    def intervals(self, z: float = Z95) -> dict:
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
