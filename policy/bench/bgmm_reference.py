#!/usr/bin/env python3
"""Python side of `cargo bench -p policy --bench bgmm`: scikit-learn's BayesianGaussianMixture
and a NumPy Student-t mixture conditional on the same data. Prints JSON timings (seconds).

Usage: python bgmm_reference.py DATA.npy   (N x 7 float64; K = 25, Dirichlet process)
"""
import json
import sys
import time
import warnings

import numpy as np
from scipy.special import gammaln, logsumexp
from sklearn.exceptions import ConvergenceWarning
from sklearn.mixture import BayesianGaussianMixture

K = 25


def median_time(f, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def fit(X, max_iter, tol=0.0):
    m = BayesianGaussianMixture(n_components=K, weight_concentration_prior_type="dirichlet_process",
                                degrees_of_freedom_prior=X.shape[1] + 2, max_iter=max_iter, tol=tol,
                                random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        m.fit(X)
    return m


class Conditioner:
    """Vectorised-over-components NumPy conditional of a Student-t mixture (paper eqs.)."""

    def __init__(self, w, nus, mus, scales, xin, yout):
        self.lw = np.log(w)
        self.nu = nus
        self.mx, self.my = mus[:, xin], mus[:, yout]
        Sxx = scales[:, xin][:, :, xin]
        Syx = scales[:, yout][:, :, xin]
        Syy = scales[:, yout][:, :, yout]
        self.Sxx_inv = np.linalg.inv(Sxx)
        self.A = Syx @ self.Sxx_inv
        self.S = Syy - self.A @ np.transpose(Syx, (0, 2, 1))
        dx = len(xin)
        self.dx = dx
        self.lnorm = (gammaln((nus + dx) / 2) - gammaln(nus / 2) - dx / 2 * np.log(nus * np.pi)
                      - 0.5 * np.linalg.slogdet(Sxx)[1])

    def t_mixture(self, x):
        diff = x - self.mx
        delta = np.einsum("ki,kij,kj->k", diff, self.Sxx_inv, diff)
        lw = self.lw + self.lnorm - (self.nu + self.dx) / 2 * np.log1p(delta / self.nu)
        lp = logsumexp(lw)
        p = np.exp(lw - lp)
        means = self.my + np.einsum("kij,kj->ki", self.A, diff)
        factor = (self.nu + delta) / (self.nu + self.dx)
        return p, means, factor, lp

    def moment_matched(self, x):
        p, means, factor, lp = self.t_mixture(x)
        nuc = self.nu + self.dx
        covs = self.S * (factor * nuc / (nuc - 2))[:, None, None]
        mean = p @ means
        d = means - mean
        cov = np.einsum("k,kij->ij", p, covs) + np.einsum("k,ki,kj->ij", p, d, d)
        return mean, cov, lp


def main():
    X = np.load(sys.argv[1])
    n, d = X.shape
    out = {"n": n, "d": d, "k": K}
    # Per iteration: (t(21 it) - t(1 it)) / 20, k-means init included in both.
    t1 = median_time(lambda: fit(X, 1), 3)
    t21 = median_time(lambda: fit(X, 21), 3)
    out["sklearn_per_iter_s"] = (t21 - t1) / 20
    t = time.perf_counter()
    m = fit(X, 1000, tol=1e-3)
    out["sklearn_fit_s"] = time.perf_counter() - t
    out["sklearn_fit_iters"] = int(m.n_iter_)

    # The posterior predictive as a Student-t mixture (eq. posterior_pred) + prior component.
    a, b = m.weight_concentration_
    rest, w = 1.0, []
    for ak, bk in zip(a, b):
        w.append(rest * ak / (ak + bk))
        rest *= bk / (ak + bk)
    nus, mus, scales = [], [], []
    for k in range(K):
        nu = m.degrees_of_freedom_[k]
        kap = m.mean_precision_[k]
        dof = nu - d + 1
        nus.append(dof); mus.append(m.means_[k])
        scales.append(m.covariances_[k] * nu * (kap + 1) / (kap * dof))
    w.append(rest)
    dof0 = m.degrees_of_freedom_prior_ - d + 1
    k0 = m.mean_precision_prior_
    nus.append(dof0); mus.append(m.mean_prior_)
    scales.append(m.covariance_prior_ * (k0 + 1) / (k0 * dof0))
    c = Conditioner(np.asarray(w), np.asarray(nus), np.asarray(mus), np.asarray(scales),
                    [0, 1, 2, 3], [4, 5, 6])
    qs = X[::25, :4][:256]
    reps = 2000

    def loop(f):
        for i in range(reps):
            f(qs[i % len(qs)])

    out["numpy_cond_t_s"] = median_time(lambda: loop(c.t_mixture), 3) / reps
    out["numpy_cond_mm_s"] = median_time(lambda: loop(c.moment_matched), 3) / reps
    print(json.dumps(out))


if __name__ == "__main__":
    main()
