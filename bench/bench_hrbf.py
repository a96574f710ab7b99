"""Benchmark: HRBF fit + 100K evaluations of f and grad f per frame.

Samples a bumpy sphere (radius ``1 + 0.1 sin(5 theta) sin(5 phi)``-like
displacement, normals from the analytic gradient) with 50K and 100K points,
fits :class:`transplant.implicit.hrbf.HRBF` with its defaults and evaluates value and
gradient at 100K points within a band of 3 sample spacings around the surface.
Prints the median of ``--repeats`` runs and the 100K / 50K cost ratio.

Usage::

    python bench/bench_hrbf.py            # 50K and 100K points, 3 repeats
    python bench/bench_hrbf.py --quick    # smoke run (5K / 10K points, 1 repeat)
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from transplant.implicit.hrbf import HRBF


def bumpy_sphere(n: int, rng: np.random.Generator, amp: float = 0.08, freq: int = 5):
    """Points and outward normals of ``F(x) = |x| - 1 - amp * g(x/|x|) = 0``."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    g = np.sin(freq * u[:, 0]) * np.sin(freq * u[:, 1]) * np.sin(freq * u[:, 2])
    r = 1.0 + amp * g
    P = u * r[:, None]
    # gradient of F(x) = |x| - 1 - amp*g(x/|x|): u - amp * (I - u u^T) grad g / |x|
    dg = freq * np.stack(
        [
            np.cos(freq * u[:, 0]) * np.sin(freq * u[:, 1]) * np.sin(freq * u[:, 2]),
            np.sin(freq * u[:, 0]) * np.cos(freq * u[:, 1]) * np.sin(freq * u[:, 2]),
            np.sin(freq * u[:, 0]) * np.sin(freq * u[:, 1]) * np.cos(freq * u[:, 2]),
        ],
        axis=1,
    )
    tang = dg - np.einsum("ij,ij->i", dg, u)[:, None] * u
    N = u - amp * tang / r[:, None]
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return P, N


def run(n: int, m: int, repeats: int, rng: np.random.Generator):
    P, N = bumpy_sphere(n, rng)
    fits, evals = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f = HRBF.fit(P, N)
        t1 = time.perf_counter()
        pick = rng.integers(0, n, size=m)
        X = P[pick] + N[pick] * rng.uniform(-3, 3, size=(m, 1)) * f.spacing
        t2 = time.perf_counter()
        f.evaluate(X)
        t3 = time.perf_counter()
        fits.append(t1 - t0)
        evals.append(t3 - t2)
    fit_s, eval_s = float(np.median(fits)), float(np.median(evals))
    tot = float(np.median(np.add(fits, evals)))
    return fit_s, eval_s, tot, f


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes, one repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--evals", type=int, default=100_000)
    args = ap.parse_args(argv)
    sizes = (5_000, 10_000) if args.quick else (50_000, 100_000)
    repeats = 1 if args.quick else max(3, args.repeats)
    m = 10_000 if args.quick else args.evals
    rng = np.random.default_rng(7)
    load = os.getloadavg()
    print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"({os.cpu_count()} cores)")
    print(f"{'points':>8} {'centres':>8} {'levels':>6} {'fit s':>7} {'eval s':>7} {'total s':>8}")
    totals = []
    for n in sizes:
        fit_s, eval_s, tot, f = run(n, m, repeats, rng)
        nc = sum(lv.centres.shape[0] for lv in f.levels)
        print(f"{n:>8} {nc:>8} {len(f.levels):>6} {fit_s:>7.3f} {eval_s:>7.3f} {tot:>8.3f}")
        totals.append(tot)
    load = os.getloadavg()
    print(f"load average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print(f"ratio {sizes[1]}/{sizes[0]} points: {totals[1] / totals[0]:.2f}x "
          f"(median of {repeats} runs, {m} evaluations each)")


if __name__ == "__main__":
    main()
