"""Compiled mesh kernels, imported by :mod:`transplant.mesh` where they are used (numba is loaded only then)."""

from __future__ import annotations

import numpy as np

from ._numba import njit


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
