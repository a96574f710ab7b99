"""Compiled mesh kernels, imported by :mod:`transplant.geometry.mesh` where they are used (numba is loaded only then)."""

from __future__ import annotations

import numpy as np

from .._util._numba import njit


@njit(cache=True, nogil=True)
def vertex_normals_kernel(V, F, N):  # pragma: no cover - compiled
    for f in range(F.shape[0]):
        i, j, k = F[f, 0], F[f, 1], F[f, 2]
        ax, ay, az = V[j, 0] - V[i, 0], V[j, 1] - V[i, 1], V[j, 2] - V[i, 2]
        bx, by, bz = V[k, 0] - V[i, 0], V[k, 1] - V[i, 1], V[k, 2] - V[i, 2]
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        for v in (i, j, k):
            N[v, 0] += nx
            N[v, 1] += ny
            N[v, 2] += nz
    for v in range(N.shape[0]):
        length = np.sqrt(N[v, 0] * N[v, 0] + N[v, 1] * N[v, 1] + N[v, 2] * N[v, 2])
        inv = 1.0 / max(length, 1e-300)
        N[v, 0] *= inv
        N[v, 1] *= inv
        N[v, 2] *= inv


@njit(cache=True, nogil=True)
def farthest_point_kernel(P, start, count, idx, d):  # pragma: no cover - compiled
    """Greedy farthest-point order of the rows of ``P`` from ``start``: ``idx`` (count,) the picks,
    ``d`` (n,) the squared distance of every row to its nearest pick (updated in place)."""
    n = P.shape[0]
    j = start
    for m in range(count):
        idx[m] = j
        x, y, z = P[j, 0], P[j, 1], P[j, 2]
        best, arg = -1.0, 0
        for i in range(n):
            dx, dy, dz = P[i, 0] - x, P[i, 1] - y, P[i, 2] - z
            e = dx * dx + dy * dy + dz * dz
            if e < d[i]:
                d[i] = e
            if d[i] > best:
                best, arg = d[i], i
        j = arg
