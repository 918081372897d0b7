#!/usr/bin/env python3
"""NumPy reference for the products-of-experts benchmark (policy/benches/products.rs).

A straightforward vectorised NumPy implementation of the same products as the Rust crate:
  * product of P Gaussians (paper eq. pog): Lambda = sum Lambda_i, mu = Lambda^{-1} sum Lambda_i mu_i;
  * mixture x Gaussian and mixture x mixture (Gales & Airey 2006): K1*K2 components with weights
    w_i w_j N(mu_i | mu_j, S_i + S_j), normalised in log space.

Usage: products_reference.py DATA.json   (written by the Rust bench)
Prints one JSON line: timings in microseconds (median over repeats) and the results, so that the
bench can check that both sides computed the same thing.
"""
import json
import sys
import timeit

import numpy as np
from scipy.special import logsumexp


def pog(means, covs):
    lams = np.linalg.inv(covs)
    lam = lams.sum(axis=0)
    eta = np.einsum("kij,kj->i", lams, means)
    cov = np.linalg.inv(lam)
    return cov @ eta, cov


def mixture_product(w1, m1, c1, w2, m2, c2):
    d = m1.shape[1]
    l1, l2 = np.linalg.inv(c1), np.linalg.inv(c2)
    lam = l1[:, None] + l2[None, :]  # (K1, K2, d, d)
    cov = np.linalg.inv(lam)
    eta = np.einsum("kij,kj->ki", l1, m1)[:, None] + np.einsum("kij,kj->ki", l2, m2)[None, :]
    mu = np.einsum("abij,abj->abi", cov, eta)
    s = c1[:, None] + c2[None, :]
    diff = m1[:, None] - m2[None, :]
    _, logdet = np.linalg.slogdet(s)
    maha = np.einsum("abi,abi->ab", diff, np.linalg.solve(s, diff[..., None])[..., 0])
    logw = np.log(w1)[:, None] + np.log(w2)[None, :] - 0.5 * (d * np.log(2 * np.pi) + logdet + maha)
    logw = (logw - logsumexp(logw)).ravel()
    return np.exp(logw), mu.reshape(-1, d), cov.reshape(-1, d, d)


def median_us(fn, min_total_s=0.3):
    number = 1
    while timeit.timeit(fn, number=number) < 0.02:
        number *= 2
    repeats = max(5, int(min_total_s / max(timeit.timeit(fn, number=number), 1e-9)))
    times = timeit.repeat(fn, number=number, repeat=min(repeats, 50))
    return 1e6 * float(np.median(times)) / number


def main():
    with open(sys.argv[1]) as f:
        data = json.load(f)
    a = [np.asarray(data["a"][k], dtype=float) for k in ("weights", "means", "covs")]
    b = [np.asarray(data["b"][k], dtype=float) for k in ("weights", "means", "covs")]
    g = [np.asarray(data["g"][k], dtype=float) for k in ("weights", "means", "covs")]
    pg = [np.asarray(data["pog"][k], dtype=float) for k in ("means", "covs")]

    mm = mixture_product(*a, *b)
    mg = mixture_product(*a, *g)
    pm, pc = pog(*pg)
    out = {
        "numpy": np.__version__,
        "mix_mix_us": median_us(lambda: mixture_product(*a, *b)),
        "mix_gauss_us": median_us(lambda: mixture_product(*a, *g)),
        "pog3_us": median_us(lambda: pog(*pg)),
        "mix_mix_weights": mm[0].tolist(),
        "mix_mix_means": mm[1].tolist(),
        "mix_gauss_weights": mg[0].tolist(),
        "pog3_mean": pm.tolist(),
        "pog3_cov": pc.tolist(),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
