"""Animation reconstruction: track a template mesh through a scan sequence.

Per frame, the template tracked at the previous frame is deformed to
minimise (Süßmuth, Zollhöfer & Greiner 2010, Eqs. 1-3)

.. math::

    E = \\alpha \\sum_i f_P(\\hat v_i)^2
        + \\sum_i \\sum_{j \\in N(i)} w_{ij}
          \\| (\\hat v_i - \\hat v_j) - R_i (v_i - v_j) \\|^2 ,

the distance to the frame's implicit surface ``f_P`` plus the ARAP energy
(Sorkine & Alexa 2007) against the rest template with cotangent weights
``w_ij``. Flip-flop optimisation alternates

1. linearising ``f_P`` at the current positions (value ``f_i``, unit gradient
   ``n_i``, ``c_i = <v_i, n_i> - f_i``), pruning vertices whose pseudo
   correspondence ``v_i - f_i n_i`` lies in a hole of the scan or whose
   normal disagrees with ``n_i``;
2. fitting the rotations ``R_i`` (SVD with the reflection fix);
3. solving the 3n x 3n SPD system of Eq. 5,

   .. math::

      \\alpha n_i n_i^T \\hat v_i + \\sum_j 4 w_{ij} (\\hat v_i - \\hat v_j)
      = \\alpha c_i n_i + \\sum_j 2 w_{ij} (R_i + R_j)(v_i - v_j)

   (with ``R_i + R_j``: the derivative of E_def printed above Eq. 4; the text
   of Eq. 5 prints a minus sign),

until the largest vertex move falls below ``tolerance`` bounding-box
diagonals.

Solver design
-------------
The system matrix ``A = 4 L (x) I_3 + alpha blockdiag(n_i n_i^T)`` changes
every iteration through the normals, but the cotangent Laplacian ``L`` never
changes. A direct Cholesky factorisation of the 3n system costs about 15x a
factorisation of ``L`` alone, so the default ``solver='pcg'`` runs a
preconditioned conjugate gradient on the 3n system, warm-started from the
current positions, whose preconditioner ``4 L + (alpha / 3) I`` (the
isotropic average of the data term: ``trace(n n^T) / 3 = 1/3``) is factorised
by CHOLMOD once per template and applied to the three coordinate columns in
one back-substitution. ``solver='cholesky'`` is the exact reference: the 3n
system's symbolic analysis is done once, its numeric factorisation is redone
each iteration.

The ARAP kernels avoid per-edge Python work: with the sparse ``(3n, n)``
matrix ``B`` of entries ``w_ij (v_i - v_j)[a]`` (precomputed), the covariances
are ``S_i[a, b] = r_i[a] v̂_i[b] - (B_a v̂)_i[b]`` with ``r = B 1`` (one sparse
product with 3 columns), and the ARAP right-hand side
``sum_j w_ij (R_i + R_j) e_ij = R_i r_i + sum_c (B_c R[:, :, c])_i`` is one
sparse product with 9 columns.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Sec. 2, Eqs. 1-5.
Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling", SGP.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Iterable, Protocol

import numpy as np
import scipy.sparse as sp

from .mesh import bbox_diagonal, cotangent_weights, laplacian, validate_mesh

__all__ = ["Tracker", "TrackResult", "track_sequence", "polar_rotations", "SignedDistance"]


class SignedDistance(Protocol):
    """What the tracker needs from a frame's implicit surface (e.g. :class:`transplant.hrbf.HRBF`)."""

    spacing: float

    def evaluate(self, X: np.ndarray):  # -> (f (m,), grad (m, 3))
        ...

    def nearest_point_distance(self, X: np.ndarray) -> np.ndarray:  # (m,)
        ...


@dataclass
class TrackResult:
    """Outcome of tracking one frame.

    Attributes
    ----------
    V : (n, 3) float64
        Tracked vertex positions.
    iterations : int
        Flip-flop iterations done (rotation fit + linear solve each).
    converged : bool
        Whether the largest vertex move fell below the tolerance within
        ``max_iterations``.
    rms : float
        Root mean square of ``f_P`` at the final vertices (all vertices).
    rms_active : float
        Same over the vertices not pruned at the final positions.
    pruned_distance : int
        Vertices pruned at the last linearisation because their pseudo
        correspondence is far from every scan point (a hole).
    pruned_angle : int
        Vertices pruned because their normal and the gradient of ``f_P``
        differ by more than the prune angle (counted among the not
        distance-pruned ones).
    seconds : float
        Wall-clock time of the step.
    energies : list of float
        Total energy ``alpha E_dist + E_def`` (over the vertices active at
        each linearisation) before every solve and at the final positions.
    max_move : float
        Largest vertex move of the last iteration (scene units).
    cg_iterations : int
        Conjugate-gradient iterations summed over the step (0 for Cholesky).
    """

    V: np.ndarray
    iterations: int
    converged: bool
    rms: float
    rms_active: float
    pruned_distance: int
    pruned_angle: int
    seconds: float
    energies: list = field(default_factory=list)
    max_move: float = 0.0
    cg_iterations: int = 0


def polar_rotations(S: np.ndarray) -> np.ndarray:
    """Closest proper rotations ``R_i = V_i U_i^T`` to covariances ``S_i = U Σ V^T``.

    Batched SVD; where ``det(V U^T) < 0`` the column of ``U`` of the smallest
    singular value is negated (Sorkine & Alexa 2007, Sec. 3).

    Parameters
    ----------
    S : (n, 3, 3) float64

    Returns
    -------
    R : (n, 3, 3) float64

    Examples
    --------
    >>> R = polar_rotations(np.diag([2.0, 1.0, -0.5])[None])
    >>> np.allclose(R[0], np.diag([1.0, 1.0, 1.0]))
    True
    """
    U, _, Vt = np.linalg.svd(S)
    det = np.linalg.det(U) * np.linalg.det(Vt)
    U[:, :, 2] *= np.where(det < 0, -1.0, 1.0)[:, None]
    return np.matmul(Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))


class Tracker:
    """Template tracker for one template mesh: everything that does not change is precomputed.

    Parameters
    ----------
    V_rest : (n, 3) float64
        Template (rest) vertex positions; the ARAP energy is measured against them.
    F : (m, 3) int64
        Template faces.
    alpha : float
        Weight of the distance term (paper Eq. 3; the paper uses 1.0), ``> 0``.
        It multiplies ``sum_i f_i^2`` directly, as in the paper: with
        dimensionless cotangent weights both terms are squared lengths.
    max_iterations : int
        Cap on flip-flop iterations per frame, ``>= 1``.
    tolerance : float
        Stop when the largest vertex move of an iteration is below
        ``tolerance`` times the template's bounding-box diagonal, ``> 0``.
    prune_distance : float
        Prune a vertex when its pseudo correspondence ``v - f n`` is farther
        than ``prune_distance`` mean scan spacings from every scan point
        (paper: 3), ``> 0``.
    prune_angle : float
        Prune a vertex when the angle between its normal and the gradient
        exceeds this many degrees (paper: 45), in ``(0, 180]``.
    solver : {'pcg', 'cholesky'}
        Linear solver of Eq. 5 (see the module notes).
    cg_tolerance : float
        PCG stops when ``|r| <= cg_tolerance |rhs|`` (Frobenius norms over the
        three columns), ``> 0``.
    cg_max_iterations : int
        Cap on PCG iterations per solve, ``>= 1``.
    rigid_iterations : int
        Gauss-Newton iterations of an optional 6-DOF point-to-plane
        pre-alignment per frame (:meth:`rigid_align`), ``>= 0``; 0 (the
        default) is the paper's method. It makes rigid motions exact, but on
        a non-rigid frame a global rigid fit can spin a nearly symmetric
        shape about its axis, so it is off by default.
    rigid_samples : int
        Vertices (an evenly spread fixed subset) used by the pre-alignment.

    Examples
    --------
    >>> import igl
    >>> from transplant.track import Tracker
    >>> V, F = igl.icosahedron() if hasattr(igl, "icosahedron") else (None, None)  # doctest: +SKIP
    """

    def __init__(
        self,
        V_rest: np.ndarray,
        F: np.ndarray,
        *,
        alpha: float = 1.0,
        max_iterations: int = 10,
        tolerance: float = 1e-4,
        prune_distance: float = 3.0,
        prune_angle: float = 45.0,
        solver: str = "pcg",
        cg_tolerance: float = 1e-5,
        cg_max_iterations: int = 200,
        rigid_iterations: int = 0,
        rigid_samples: int = 4000,
    ):
        V_rest = np.ascontiguousarray(V_rest, dtype=np.float64)
        F = np.ascontiguousarray(F, dtype=np.int64)
        validate_mesh(V_rest, F, "template")
        if not (np.isfinite(alpha) and alpha > 0):
            raise ValueError(f"alpha must be a positive number, got {alpha}")
        if int(max_iterations) < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
        if not (np.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be positive, got {tolerance}")
        if not (np.isfinite(prune_distance) and prune_distance > 0):
            raise ValueError(f"prune_distance must be positive (in mean scan spacings), got {prune_distance}")
        if not (0 < prune_angle <= 180):
            raise ValueError(f"prune_angle must be in (0, 180] degrees, got {prune_angle}")
        if solver not in {"pcg", "cholesky"}:
            raise ValueError(f"solver must be 'pcg' or 'cholesky', got {solver!r}")
        if not (np.isfinite(cg_tolerance) and cg_tolerance > 0):
            raise ValueError(f"cg_tolerance must be positive, got {cg_tolerance}")
        if int(cg_max_iterations) < 1:
            raise ValueError(f"cg_max_iterations must be >= 1, got {cg_max_iterations}")
        if int(rigid_iterations) < 0:
            raise ValueError(f"rigid_iterations must be >= 0 (0 disables the rigid pre-alignment), got {rigid_iterations}")
        if int(rigid_samples) < 6:
            raise ValueError(f"rigid_samples must be >= 6, got {rigid_samples}")

        self.V_rest, self.F = V_rest, F
        self.n = n = len(V_rest)
        self.alpha = float(alpha)
        self.max_iterations = int(max_iterations)
        self.tolerance = float(tolerance)
        self.prune_distance = float(prune_distance)
        self.prune_angle = float(prune_angle)
        self._cos_prune = float(np.cos(np.radians(prune_angle)))
        self.solver = solver
        self.cg_tolerance = float(cg_tolerance)
        self.cg_max_iterations = int(cg_max_iterations)
        self.diagonal = bbox_diagonal(V_rest)
        self.rigid_iterations = int(rigid_iterations)
        # an evenly spread, fixed vertex subset for the 6-DOF pre-alignment
        self._rigid_idx = np.unique(np.linspace(0, n - 1, min(int(rigid_samples), n)).astype(np.int64))

        W = sp.csr_matrix(cotangent_weights(V_rest, F))
        W.sort_indices()
        self.W = W
        self.L = laplacian(W).tocsr()
        self._K = (4.0 * self.L).tocsr()  # the 4 w_ij (v_i - v_j) block of Eq. 5, per coordinate
        # ARAP kernels: B = [B_0; B_1; B_2], (B_a)_ij = w_ij (v_i - v_j)[a]
        i = np.repeat(np.arange(n), np.diff(W.indptr))
        j = W.indices.astype(np.int64)
        we = W.data[:, None] * (V_rest[i] - V_rest[j])
        self._B = sp.csr_matrix(
            (we.T.ravel(), (np.concatenate([i, i + n, i + 2 * n]), np.tile(j, 3))), shape=(3 * n, n)
        )
        self._r = np.ascontiguousarray(np.stack([np.bincount(i, we[:, a], minlength=n) for a in range(3)], axis=1))
        self._w_i, self._w_j, self._w = i, j, W.data.copy()
        self._e = V_rest[i] - V_rest[j]
        # vertex normals: face-to-vertex incidence, summed area-weighted face normals
        m = len(F)
        self._VF = sp.csr_matrix((np.ones(3 * m), (F.T.ravel(), np.tile(np.arange(m), 3))), shape=(n, m))
        # a tiny pull to the current positions keeps the system definite when every vertex is pruned
        self._eps = 1e-9 * float(self.L.diagonal().mean())

        from sksparse.cholmod import analyze, cholesky

        if solver == "pcg":
            beta = self.alpha / 3.0
            self._precond = cholesky(sp.csc_matrix(self._K + sp.identity(n) * (beta + self._eps)))
        else:
            self._Kbig = sp.kron(self._K, sp.identity(3), format="csc")
            # pattern of the 3x3 diagonal blocks of alpha n n^T
            bi = np.repeat(np.arange(3 * n).reshape(n, 3), 3, axis=1).ravel()
            bj = np.tile(np.arange(3 * n).reshape(n, 3), (1, 3)).ravel()
            self._blk_i, self._blk_j = bi, bj
            self._chol = analyze(self._assemble_big(np.ones((n, 3)) / np.sqrt(3.0)))

    # ------------------------------------------------------------------ kernels
    def vertex_normals(self, V: np.ndarray) -> np.ndarray:
        """Area-weighted unit vertex normals of the template connectivity at positions ``V`` (n, 3)."""
        F = self.F
        fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        N = self._VF @ fn
        return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)

    def rotations(self, V: np.ndarray) -> np.ndarray:
        """Optimal ARAP rotations for positions ``V`` (n, 3) -> (n, 3, 3)."""
        n = self.n
        BV = (self._B @ V).reshape(3, n, 3)  # [a, i, b]
        S = self._r[:, :, None] * V[:, None, :] - BV.transpose(1, 0, 2)
        return polar_rotations(S)

    def arap_rhs(self, R: np.ndarray) -> np.ndarray:
        """``b_i = sum_j w_ij (R_i + R_j)(v_i - v_j)`` for rotations ``R`` (n, 3, 3) -> (n, 3)."""
        n = self.n
        BR = (self._B @ R.reshape(n, 9)).reshape(3, n, 3, 3)  # [c, i, a, c']
        cross = BR[0, :, :, 0] + BR[1, :, :, 1] + BR[2, :, :, 2]
        return np.einsum("iab,ib->ia", R, self._r) + cross

    def arap_energy(self, V: np.ndarray, R: np.ndarray | None = None) -> float:
        """ARAP energy (paper Eq. 2) of positions ``V``; rotations fitted when not given."""
        if R is None:
            R = self.rotations(V)
        i, j = self._w_i, self._w_j
        r = (V[i] - V[j]) - np.einsum("eab,eb->ea", R[i], self._e)
        return float(np.sum(self._w * np.einsum("ea,ea->e", r, r)))

    def _assemble_big(self, N: np.ndarray) -> sp.csc_matrix:
        n = self.n
        blk = self.alpha * (N[:, :, None] * N[:, None, :]) + self._eps * np.eye(3)
        D = sp.csc_matrix((blk.ravel(), (self._blk_i, self._blk_j)), shape=(3 * n, 3 * n))
        return (self._Kbig + D).tocsc()

    def _matvec(self, X: np.ndarray, N: np.ndarray) -> np.ndarray:
        Y = self._K @ X
        Y += (self.alpha * np.einsum("ij,ij->i", N, X))[:, None] * N
        Y += self._eps * X
        return Y

    def _solve(self, N: np.ndarray, rhs: np.ndarray, X0: np.ndarray) -> tuple[np.ndarray, int]:
        """Solve Eq. 5 for (n, 3) positions; returns the solution and the CG iteration count."""
        if self.solver == "cholesky":
            self._chol.cholesky_inplace(self._assemble_big(N))
            return self._chol(rhs.ravel()).reshape(self.n, 3), 0
        X = X0.copy()
        R = rhs - self._matvec(X, N)
        stop = self.cg_tolerance * np.linalg.norm(rhs)
        if np.linalg.norm(R) <= stop:
            return X, 0
        Z = self._precond(R)
        P = Z.copy()
        rz = np.vdot(R, Z)
        for k in range(1, self.cg_max_iterations + 1):
            AP = self._matvec(P, N)
            a = rz / np.vdot(P, AP)
            X += a * P
            R -= a * AP
            if np.linalg.norm(R) <= stop:
                return X, k
            Z = self._precond(R)
            rz_new = np.vdot(R, Z)
            P *= rz_new / rz
            P += Z
            rz = rz_new
        return X, self.cg_max_iterations

    # ---------------------------------------------------------------- tracking
    def linearise(self, sdf: SignedDistance, V: np.ndarray, idx: np.ndarray | None = None):
        """Value, unit gradient (zero where pruned) and prune masks of ``sdf`` at ``V``.

        Returns
        -------
        f : (n,) float64
        N : (n, 3) float64
            Unit gradients, zero rows for pruned vertices.
        far : (n,) bool
            Pseudo correspondence ``v - f n`` farther than ``prune_distance``
            spacings from every scan point.
        turned : (n,) bool
            Not ``far``, but the vertex normal and the gradient differ by
            more than ``prune_angle`` (or the gradient vanishes).
        """
        VN = self.vertex_normals(V)
        if idx is not None:
            V, VN = V[idx], VN[idx]
        m = len(V)
        f, g = sdf.evaluate(V)
        f = np.asarray(f, dtype=np.float64).reshape(-1)
        g = np.asarray(g, dtype=np.float64)
        if f.shape != (m,) or g.shape != (m, 3):
            raise ValueError(f"sdf.evaluate must return f ({m},) and grad ({m}, 3), got {f.shape} and {g.shape}")
        if not (np.isfinite(f).all() and np.isfinite(g).all()):
            raise RuntimeError("the signed distance function returned NaN or infinite values at the mesh vertices")
        gl = np.linalg.norm(g, axis=1)
        N = g / np.maximum(gl, 1e-300)[:, None]
        pc = V - f[:, None] * N
        far = np.asarray(sdf.nearest_point_distance(pc)).reshape(-1) > self.prune_distance * float(sdf.spacing)
        cos = np.einsum("ij,ij->i", VN, N)
        turned = ~far & ((cos < self._cos_prune) | (gl < 1e-12))
        N[far | turned] = 0.0
        return f, N, far, turned

    def rigid_align(self, sdf: SignedDistance, V: np.ndarray) -> tuple[np.ndarray, int]:
        """Rigidly move ``V`` onto the frame: point-to-plane Gauss-Newton over 6 DOF.

        Minimises ``sum_i (f_i + <n_i, w x (v_i - c) + t>)^2`` over the
        unpruned vertices of a fixed subset, re-linearising ``f`` each step,
        until the largest move is below the tracking tolerance.

        Returns
        -------
        V : (n, 3) float64
        iterations : int
        """
        idx = self._rigid_idx
        tol = self.tolerance * self.diagonal
        for k in range(1, self.rigid_iterations + 1):
            f, N, _, _ = self.linearise(sdf, V, idx)
            act = np.any(N != 0.0, axis=1)
            if act.sum() < 6:
                return V, k - 1
            c = V[idx[act]].mean(axis=0)
            P = V[idx[act]] - c
            J = np.hstack([np.cross(P, N[act]), N[act]])  # d r / d (w, t)
            H = J.T @ J
            H += 1e-9 * np.trace(H) * np.eye(6)
            x = -np.linalg.solve(H, J.T @ f[act])
            w, t = x[:3], x[3:]
            theta = float(np.linalg.norm(w))
            K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
            Rm = np.eye(3) if theta < 1e-15 else (
                np.eye(3) + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * (K @ K)
            )
            V_new = (V - c) @ Rm.T + c + t
            move = float(np.sqrt(np.max(np.sum((V_new - V) ** 2, axis=1))))
            V = V_new
            if move < tol:
                return V, k
        return V, self.rigid_iterations

    def _check(self, V_init: np.ndarray, sdf) -> np.ndarray:
        V = np.asarray(V_init, dtype=np.float64)
        if V.shape != (self.n, 3):
            raise ValueError(f"V_init must have the template's shape ({self.n}, 3), got {V.shape}")
        if not np.isfinite(V).all():
            raise ValueError(
                f"V_init has {int((~np.isfinite(V)).any(axis=1).sum())} vertices with NaN or infinite "
                "coordinates; pass the previous frame's finite result"
            )
        for attr in ("evaluate", "nearest_point_distance", "spacing"):
            if not hasattr(sdf, attr):
                raise ValueError(f"sdf {type(sdf).__name__} has no {attr!r}; pass a transplant.hrbf.HRBF or an object with the same methods")
        if not (np.isfinite(float(sdf.spacing)) and float(sdf.spacing) > 0):
            raise ValueError(f"sdf.spacing must be a positive number, got {sdf.spacing}")
        return np.array(V, copy=True)

    def step(self, sdf: SignedDistance, V_init: np.ndarray) -> TrackResult:
        """Fit the template to one frame, starting from ``V_init`` (the previous frame).

        Parameters
        ----------
        sdf : SignedDistance
            The frame's implicit surface: ``evaluate(X) -> (f, grad)``,
            ``nearest_point_distance(X)``, ``spacing``.
        V_init : (n, 3) float64
            Starting positions (the mesh tracked at the previous frame).

        Returns
        -------
        TrackResult
            Non-convergence within ``max_iterations`` is reported in
            ``converged``; it is not an error.

        Raises
        ------
        ValueError
            ``V_init`` of the wrong shape or non-finite; ``sdf`` missing a method.
        RuntimeError
            The signed distance function returns non-finite values.

        References
        ----------
        Süßmuth, Zollhöfer & Greiner 2010, Sec. 2, Eqs. 3-5 and pruning.
        """
        t0 = time.perf_counter()
        V = self._check(V_init, sdf)
        tol = self.tolerance * self.diagonal
        energies: list[float] = []
        converged, move, cg_total, it = False, np.inf, 0, 0
        if self.rigid_iterations:
            V, _ = self.rigid_align(sdf, V)
        while it < self.max_iterations:
            f, N, far, turned = self.linearise(sdf, V)
            active = ~(far | turned)
            R = self.rotations(V)
            energies.append(self.alpha * float(np.sum(f[active] ** 2)) + self.arap_energy(V, R))
            c = np.einsum("ij,ij->i", V, N) - f * active
            rhs = (self.alpha * c)[:, None] * N + 2.0 * self.arap_rhs(R) + self._eps * V
            V_new, k = self._solve(N, rhs, V)
            cg_total += k
            it += 1
            move = float(np.sqrt(np.max(np.sum((V_new - V) ** 2, axis=1))))
            V = V_new
            if move < tol:
                converged = True
                break
        f, N, far, turned = self.linearise(sdf, V)
        active = ~(far | turned)
        energies.append(self.alpha * float(np.sum(f[active] ** 2)) + self.arap_energy(V))
        return TrackResult(
            V=V,
            iterations=it,
            converged=converged,
            rms=float(np.sqrt(np.mean(f**2))),
            rms_active=float(np.sqrt(np.mean(f[active] ** 2))) if active.any() else float("nan"),
            pruned_distance=int(far.sum()),
            pruned_angle=int(turned.sum()),
            seconds=time.perf_counter() - t0,
            energies=energies,
            max_move=move,
            cg_iterations=cg_total,
        )


def track_sequence(
    V_rest: np.ndarray,
    F: np.ndarray,
    sdfs: Iterable[SignedDistance],
    *,
    V_init: np.ndarray | None = None,
    **options,
) -> list[TrackResult]:
    """Track a template through a sequence of frames (paper Sec. 2).

    Parameters
    ----------
    V_rest : (n, 3) float64
        Template positions (rest shape of the ARAP energy).
    F : (m, 3) int64
    sdfs : iterable of SignedDistance
        One implicit surface per frame, in time order (e.g. fitted HRBFs).
    V_init : (n, 3) float64, optional
        Starting positions for the first frame (default: ``V_rest``).
    **options
        Keyword arguments of :class:`Tracker`.

    Returns
    -------
    list of TrackResult
        One per frame; frame ``t`` starts from the result of frame ``t - 1``.
    """
    tracker = Tracker(V_rest, F, **options)
    V = tracker.V_rest if V_init is None else V_init
    results = []
    for sdf in sdfs:
        res = tracker.step(sdf, V)
        results.append(res)
        V = res.V
    return results
