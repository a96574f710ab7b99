"""The per-frame solver of the tracker: ARAP + point-to-plane flip-flop (paper Sec. 2, Eqs. 1-5).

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
2. fitting the rotations ``R_i`` (closest rotation to the covariance,
   Newton's method on SO(3) warm-started from the previous iteration's
   rotations, :func:`transplant.deform.arap.rotations_newton`);
3. solving the 3n x 3n SPD system of Eq. 5,

   .. math::

      \\alpha n_i n_i^T \\hat v_i + \\sum_j 4 w_{ij} (\\hat v_i - \\hat v_j)
      = \\alpha c_i n_i + \\sum_j 2 w_{ij} (R_i + R_j)(v_i - v_j)

   (with ``R_i + R_j``: the derivative of E_def printed above Eq. 4; the text
   of Eq. 5 prints a minus sign).

Stopping
--------
With noisy scans the vertices keep jittering by a fraction of the noise, so
a test on the largest vertex move alone rarely fires. An iteration stops the
frame when either its largest vertex move is below ``tolerance`` bounding-box
diagonals (``'move'``) or it lowered the energy by less than
``energy_tolerance`` of its value (``'energy'``; both energies summed over
the vertices active at the earlier linearisation, so that a change of the
pruned set does not count as progress). An iteration that raises the energy
is discarded and stops the frame. The surface is evaluated once per
iteration, at all vertices: that evaluation serves the stopping test, the
reported residuals and the next linearisation.

Coverage term (a deviation from the paper)
------------------------------------------
``E_dist`` is one-sided: it measures how far each vertex is from the scan,
never whether the scan is covered by the mesh. Where a deformation stretches
a smooth part (the scan shows a longer body) the ARAP term prefers to slide
the unstretched template along the surface and leave part of the scan
uncovered; the vertices at the retracted end see the scan's side wall as
their nearest surface and are pruned by the angle test, so nothing pulls
them back. With ``coverage > 0`` the energy gets the scan-to-mesh
counterpart of the point-to-plane term,

.. math::

    E_{cov} = \\frac{n}{s} \\sum_k \\langle v_{i(k)} - p_k, m_{i(k)} \\rangle^2 ,

over ``s`` evenly spread scan points ``p_k`` (``sdf.points``), with
``i(k)`` the vertex nearest to ``p_k`` and ``m_i`` the unit vertex normal,
both taken at the linearisation like ``n_i`` and ``c_i``; ``n / s`` makes
the two data terms commensurate. It is added as ``alpha * coverage *
E_cov``. A pair is dropped when its vertex lies on the template's boundary
(scan parts the template does not contain) or when ``m_i`` and the
gradient of ``f_P`` at ``p_k`` differ by more than ``coverage_angle``
(default 90 degrees: only opposite-facing pairs, e.g. the two sides of a
thin part). The paper's 45 degrees would drop exactly the pairs that
matter: at a retracted end the end cap's normals are nearly orthogonal to
the side wall's gradient.
The system of Eq. 5 keeps its structure: the diagonal block of vertex ``i``
becomes ``alpha (n_i n_i^T + coverage c_i m_i m_i^T)`` with ``c_i`` the
pair count (scaled by ``n / s``), the right-hand side gains ``alpha
coverage (n / s) sum_k <p_k, m_i> m_i``. Scan points lie on flat faces
between the vertices' tangent planes, which biases a static frame by
``O(h^2 kappa)``; docs/measurements.md quotes the term's measured effect and cost.
The default is 1; 0 is the paper's energy.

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
one back-substitution. The inner solves are inexact (a Newton-Krylov forcing
term): PCG stops when its residual has dropped by the factor
``min(cg_forcing, max(cg_forcing_min, relative energy decrease of the
previous iteration))``, so early, far-from-converged iterations solve
loosely and late ones more tightly. The floor ``cg_forcing_min`` (0.05)
keeps the late iterations of a slowly converging frame (fast motion: 1-2%
energy decrease per iteration) from solving tighter than that progress
needs; without it horse-gallop at 10K vertices takes 10% longer per frame
(docs/measurements.md, Stage 2).
The coverage term's blocks enter the matrix-vector products only, not the
preconditioner.
Warm-started CG lowers the quadratic model monotonically, so an inexact
solve is still a descent step. ``solver='cholesky'`` is the exact reference:
the 3n system's symbolic analysis is done once, its numeric factorisation is
redone each iteration.

The ARAP covariances and right-hand sides are those of
:class:`transplant.deform.arap.ARAPKernel` (sparse products of the weight matrix
with (n, 12) arrays, no per-edge Python work). The energy needs no per-edge
pass either:
``E_def = 2 tr(V̂^T L V̂) - 2 sum_i tr(R_i S_i) + sum_ij w_ij |e_ij|^2``.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Secs. 2 and 3, Eqs. 1-5.
Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling", SGP.
Sumner, Schmid & Pauly 2007, "Embedded deformation for shape manipulation",
SIGGRAPH.
Eisenstat & Walker 1996, "Choosing the forcing terms in an inexact Newton
method", SIAM J. Sci. Comput. 17(1).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from sksparse.cholmod import analyze, cholesky

from ..deform.arap import ARAPKernel, fit_rotations, rotations_newton
from ..implicit.kernel import PointGrid
from ..geometry.mesh import bbox_diagonal, boundary_vertices, cotangent_weights, laplacian, vertex_normals
from ..implicit.sdf import SignedDistance, prune_masks

__all__ = ["FrameSolver", "FlipFlop"]


class _State(NamedTuple):
    """Linearisation, rotations and energy at one set of positions (internal)."""

    V: np.ndarray  # (n, 3)
    f: np.ndarray  # (n,) values of f_P
    N: np.ndarray  # (n, 3) unit gradients, zero rows where pruned
    far: np.ndarray  # (n,) bool
    turned: np.ndarray  # (n,) bool
    active: np.ndarray  # (n,) bool
    R: np.ndarray  # (n, 3, 3) ARAP rotations fitted to V
    E_def: float  # ARAP energy with R
    cov: "_Coverage | None"  # scan-to-mesh pairs linearised at V (None: term off)


class _Coverage(NamedTuple):
    """The coverage term linearised at one set of positions (internal).

    ``E_cov(X) = sum_i (c_i (m_i . x_i)^2 - 2 b_i (m_i . x_i)) + e0``, the
    pairs and normals fixed (weights included).
    """

    M: np.ndarray  # (n, 3) unit vertex normals at the linearisation
    c: np.ndarray  # (n,) weighted pair count per vertex
    b: np.ndarray  # (n,) weighted sum of <p_k, m_i>
    e0: float  # weighted sum of <p_k, m_i>^2
    pairs: int  # pairs kept

    def energy(self, X: np.ndarray) -> float:
        """``E_cov`` (weights included) at positions ``X`` (n, 3) with these pairs and normals."""
        t = np.einsum("ij,ij->i", X, self.M)
        return max(_dot(self.c, t * t) - 2.0 * _dot(self.b, t) + self.e0, 0.0)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """``sum(a * b)`` without BLAS.

    OpenBLAS runs dot products longer than 10^4 entries on all cores, and its
    threads then busy-wait, taking the cores from the compiled HRBF kernel
    that runs next (measured: 0.43 s against 0.27 s per 15K-vertex frame).
    """
    return float(np.einsum("i,i->", a.ravel(), b.ravel()))


def _norm(a: np.ndarray) -> float:
    """Euclidean norm of all entries, without BLAS (see :func:`_dot`)."""
    return float(np.sqrt(np.einsum("i,i->", a.ravel(), a.ravel())))


class FlipFlop(NamedTuple):
    """Outcome of :meth:`FrameSolver.flip_flop` on one frame."""

    state: _State  #: linearisation at the final positions
    energies: list  #: energy of the start and after every kept iteration
    stop: str  #: 'move', 'energy' or 'max_iterations'
    move: float  #: largest vertex move of the last iteration
    cg_iterations: int  #: conjugate-gradient iterations summed over the iterations
    iterations: int  #: iterations done (a discarded last one included)
    evaluations: int  #: evaluations of f_P at all vertices


class FrameSolver:
    """Everything of the tracker's energy that depends on the template only, and the flip-flop over it.

    The cotangent weights, Laplacian, ARAP kernel and the factorised
    preconditioner (or the symbolic analysis of the 3n system) are built
    once per template; :meth:`flip_flop` fits one frame from a start.

    Parameters
    ----------
    V_rest : (n, 3) float64
        Template positions (validated by the caller).
    F : (m, 3) int64
    settings : transplant.settings.TrackSettings
        The tracker's settings (validated by :class:`transplant.tracking.Tracker`):
        ``alpha``, the stopping tolerances, pruning, solver and coverage
        options are read from it.
    """

    def __init__(self, V_rest: np.ndarray, F: np.ndarray, settings):
        s = settings
        n = len(V_rest)
        self.V_rest, self.F, self.n = V_rest, F, n
        self.alpha = float(s.alpha)
        self.max_iterations = int(s.max_iterations)
        self.tolerance = float(s.tolerance)
        self.energy_tolerance = float(s.energy_tolerance)
        self.prune_distance = float(s.prune_distance)
        self.prune_angle = float(s.prune_angle)
        self._cos_prune = float(np.cos(np.radians(s.prune_angle)))
        self.solver = s.solver
        self.cg_tolerance = float(s.cg_tolerance)
        self.cg_max_iterations = int(s.cg_max_iterations)
        self.cg_forcing = float(s.cg_forcing)
        self.cg_forcing_min = float(s.cg_forcing_min)
        self.diagonal = bbox_diagonal(V_rest)
        self.coverage = float(s.coverage)
        self.coverage_samples = n if s.coverage_samples is None else int(s.coverage_samples)
        self.coverage_angle = float(s.coverage_angle)
        self._cos_coverage = float(np.cos(np.radians(s.coverage_angle)))
        self._sdf_seconds = 0.0  # running total of the time spent in the sdf at all vertices

        W = sp.csr_matrix(cotangent_weights(V_rest, F))
        W.sort_indices()
        self.W = W
        self.L = laplacian(W).tocsr()
        self._K = (4.0 * self.L).tocsr()  # the 4 w_ij (v_i - v_j) block of Eq. 5, per coordinate
        # ARAP covariances and right-hand sides by sparse products (transplant.deform.arap)
        self._arap = ARAPKernel(V_rest, W)
        i = np.repeat(np.arange(n), np.diff(W.indptr))
        j = W.indices.astype(np.int64)
        self._w_i, self._w_j, self._w = i, j, W.data.copy()
        self._e = V_rest[i] - V_rest[j]
        self._we2 = float(np.sum(W.data * np.einsum("ea,ea->e", self._e, self._e)))  # sum_ij w_ij |e_ij|^2
        # grid cell of the coverage term's nearest-vertex search: two mean edge lengths
        self._pair_cell = 2.0 * float(np.sqrt(np.einsum("ea,ea->e", self._e, self._e)).mean())
        # template boundary vertices: the coverage term pairs no scan point with them
        self._boundary = boundary_vertices(F, n)
        # a tiny pull to the current positions keeps the system definite when every vertex is pruned
        self._eps = 1e-9 * float(self.L.diagonal().mean())

        if self.solver == "pcg":
            beta = self.alpha / 3.0
            self._precond = cholesky(sp.csc_matrix(self._K + sp.identity(n) * (beta + self._eps)), mode="simplicial")
        else:
            self._Kbig = sp.kron(self._K, sp.identity(3), format="csc")
            # pattern of the 3x3 diagonal blocks of alpha n n^T
            bi = np.repeat(np.arange(3 * n).reshape(n, 3), 3, axis=1).ravel()
            bj = np.tile(np.arange(3 * n).reshape(n, 3), (1, 3)).ravel()
            self._blk_i, self._blk_j = bi, bj
            self._chol = analyze(self._assemble_big(np.ones((n, 3)) / np.sqrt(3.0)))


    def vertex_normals(self, V: np.ndarray) -> np.ndarray:
        """Area-weighted unit vertex normals of the template connectivity at positions ``V`` (n, 3)."""
        return vertex_normals(V, self.F)

    def covariances(self, V: np.ndarray) -> np.ndarray:
        """ARAP covariances ``S_i = sum_j w_ij e_ij ê_ij^T`` of positions ``V`` (n, 3) -> (n, 3, 3).

        :meth:`transplant.deform.arap.ARAPKernel.covariances` (one sparse product).
        """
        return self._arap.covariances(V).transpose(2, 0, 1)

    def rotations(self, V: np.ndarray, R0: np.ndarray | None = None) -> np.ndarray:
        """Optimal ARAP rotations for positions ``V`` (n, 3) -> (n, 3, 3).

        Newton's method on SO(3) (:func:`transplant.deform.arap.rotations_newton`),
        warm-started from ``R0`` (n, 3, 3) when given; the result does not
        depend on the start beyond the iteration's tolerance.
        """
        return rotations_newton(self.covariances(V), R0)

    def arap_rhs(self, R: np.ndarray) -> np.ndarray:
        """``b_i = sum_j w_ij (R_i + R_j)(v_i - v_j)`` for rotations ``R`` (n, 3, 3) -> (n, 3).

        :meth:`transplant.deform.arap.ARAPKernel.rhs` (one sparse product).
        """
        return self._arap.rhs(R.transpose(1, 2, 0))

    def arap_energy(self, V: np.ndarray, R: np.ndarray | None = None) -> float:
        """ARAP energy (paper Eq. 2) of positions ``V``; rotations fitted when not given.

        Sums the residual of every edge (the reference the fast expression of
        :meth:`state` is checked against).
        """
        if R is None:
            R = fit_rotations(self.covariances(V))
        i, j = self._w_i, self._w_j
        r = (V[i] - V[j]) - np.einsum("eab,eb->ea", R[i], self._e)
        return float(np.sum(self._w * np.einsum("ea,ea->e", r, r)))

    def _arap_energy_fast(self, V: np.ndarray, R: np.ndarray, S: np.ndarray) -> float:
        """``2 tr(V^T L V) - 2 sum_i tr(R_i S_i) + sum w |e|^2`` (no per-edge pass)."""
        e = 2.0 * _dot(V, self.L @ V) - 2.0 * float(np.einsum("iab,iba->", R, S)) + self._we2
        return max(e, 0.0)

    def _assemble_big(self, N: np.ndarray, cov: _Coverage | None = None) -> sp.csc_matrix:
        n = self.n
        blk = self.alpha * (N[:, :, None] * N[:, None, :]) + self._eps * np.eye(3)
        if cov is not None:
            blk += (self.alpha * cov.c)[:, None, None] * (cov.M[:, :, None] * cov.M[:, None, :])
        D = sp.csc_matrix((blk.ravel(), (self._blk_i, self._blk_j)), shape=(3 * n, 3 * n))
        return (self._Kbig + D).tocsc()

    def _matvec(self, X: np.ndarray, N: np.ndarray, cov: _Coverage | None = None) -> np.ndarray:
        Y = self._K @ X
        Y += (self.alpha * np.einsum("ij,ij->i", N, X))[:, None] * N
        if cov is not None:
            Y += (self.alpha * cov.c * np.einsum("ij,ij->i", cov.M, X))[:, None] * cov.M
        Y += self._eps * X
        return Y

    def _solve(
        self, N: np.ndarray, rhs: np.ndarray, X0: np.ndarray, eta: float = 0.0, cov: _Coverage | None = None
    ) -> tuple[np.ndarray, int]:
        """Solve Eq. 5 (with the coverage blocks of ``cov``) for (n, 3) positions.

        Returns the solution and the CG iteration count. PCG from ``X0``
        stops when ``|r| <= max(cg_tolerance |rhs|, eta |r_0|)``. The test is
        relative, so it does not depend on the unit; it does depend on where
        the scans lie relative to the origin (``|rhs|`` grows with it).
        """
        if self.solver == "cholesky":
            self._chol.cholesky_inplace(self._assemble_big(N, cov))
            return self._chol(rhs.ravel()).reshape(self.n, 3), 0
        X = X0.copy()
        R = rhs - self._matvec(X, N, cov)
        r0 = _norm(R)
        stop = max(self.cg_tolerance * _norm(rhs), eta * r0)
        if r0 <= stop:
            return X, 0
        Z = self._precond(R)
        P = Z.copy()
        rz = _dot(R, Z)
        for k in range(1, self.cg_max_iterations + 1):
            AP = self._matvec(P, N, cov)
            a = rz / _dot(P, AP)
            X += a * P
            R -= a * AP
            if _norm(R) <= stop:
                return X, k
            Z = self._precond(R)
            rz_new = _dot(R, Z)
            P *= rz_new / rz
            P += Z
            rz = rz_new
        return X, self.cg_max_iterations

    def linearise(self, sdf: SignedDistance, V: np.ndarray, idx: np.ndarray | None = None):
        """Value, unit gradient (zero where pruned) and prune masks of ``sdf`` at ``V``.

        One ``sdf.evaluate`` (value and gradient together) and one
        ``sdf.nearest_point_distance`` (the hole test) per call.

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
        ts = time.perf_counter()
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
        far, turned = prune_masks(sdf, pc, VN, N, self.prune_distance, self._cos_prune)
        if idx is None:
            self._sdf_seconds += time.perf_counter() - ts
        turned |= ~far & (gl < 1e-12)
        N[far | turned] = 0.0
        return f, N, far, turned

    def coverage_samples_of(self, sdf: SignedDistance) -> tuple[np.ndarray, np.ndarray]:
        """The coverage term's scan points of one frame and the unit gradients of ``f_P`` there.

        Returns
        -------
        P : (s, 3) float64
            ``sdf.points``, or an evenly spread fixed subset of
            ``coverage_samples`` of them.
        G : (s, 3) float64
            Unit gradients of ``sdf`` at ``P`` (zero where it vanishes).
        """
        P = getattr(sdf, "points", None)
        if P is None:
            raise ValueError(
                f"coverage > 0 needs the scan points: sdf {type(sdf).__name__} has no 'points' "
                "(pass a transplant.implicit.hrbf.HRBF, or coverage=0)"
            )
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        if len(P) > self.coverage_samples:
            P = P[np.unique(np.linspace(0, len(P) - 1, self.coverage_samples).astype(np.int64))]
        ts = time.perf_counter()
        _, g = sdf.evaluate(P)
        self._sdf_seconds += time.perf_counter() - ts
        g = np.asarray(g, dtype=np.float64)
        gl = np.linalg.norm(g, axis=1, keepdims=True)
        return np.ascontiguousarray(P), np.where(gl > 1e-12, g / np.maximum(gl, 1e-300), 0.0)

    def coverage_pairs(self, V: np.ndarray, P: np.ndarray, G: np.ndarray) -> _Coverage:
        """Linearise the coverage term at positions ``V`` (n, 3) for scan points ``P`` (s, 3), gradients ``G`` (s, 3).

        Each scan point is paired with its nearest vertex; pairs on the
        template boundary or whose vertex normal and ``G`` differ by more
        than ``coverage_angle`` are dropped. Weights ``coverage * n / s``.
        """
        M = self.vertex_normals(V)
        _, i = PointGrid(V, self._pair_cell).nearest(P)
        keep = ~self._boundary[i] & (np.einsum("ij,ij->i", M[i], G) >= self._cos_coverage)
        i, Pk = i[keep], P[keep]
        w = self.coverage * self.n / len(P)
        pm = np.einsum("ij,ij->i", Pk, M[i])
        c = w * np.bincount(i, minlength=self.n).astype(np.float64)
        b = w * np.bincount(i, weights=pm, minlength=self.n)
        return _Coverage(M, c, b, w * _dot(pm, pm), int(keep.sum()))

    def state(self, sdf: SignedDistance, V: np.ndarray, R0: np.ndarray | None, samples=None) -> _State:
        f, N, far, turned = self.linearise(sdf, V)
        S = self.covariances(V)
        R = rotations_newton(S, R0)
        cov = None if samples is None else self.coverage_pairs(V, *samples)
        return _State(V, f, N, far, turned, ~(far | turned), R, self._arap_energy_fast(V, R, S), cov)

    def energy(self, st: _State, active: np.ndarray | None = None, cov: _Coverage | None = None) -> float:
        """``alpha (E_dist + coverage E_cov) + E_def`` of ``st`` over ``active``, ``E_cov`` with the pairs of ``cov``."""
        act = st.active if active is None else active
        E = self.alpha * float(np.sum(st.f[act] ** 2)) + st.E_def
        cov = st.cov if cov is None else cov
        if cov is not None:
            E += self.alpha * cov.energy(st.V)
        return E

    def flip_flop(self, sdf: SignedDistance, st: _State, samples) -> FlipFlop:
        """The flip-flop iterations of Sec. 2 from state ``st`` (``samples``: the coverage term's, or None)."""
        tol = self.tolerance * self.diagonal
        evaluations = 0
        energies = [self.energy(st)]
        stop, move, cg_total, it = "max_iterations", np.inf, 0, 0
        eta = self.cg_forcing
        while it < self.max_iterations:
            c = np.einsum("ij,ij->i", st.V, st.N) - st.f * st.active
            rhs = (self.alpha * c)[:, None] * st.N + 2.0 * self.arap_rhs(st.R) + self._eps * st.V
            if st.cov is not None:
                rhs += (self.alpha * st.cov.b)[:, None] * st.cov.M
            V_new, k = self._solve(st.N, rhs, st.V, eta, st.cov)
            cg_total += k
            it += 1
            move = float(np.sqrt(np.max(np.sum((V_new - st.V) ** 2, axis=1))))
            new = self.state(sdf, V_new, st.R, samples)
            evaluations += 1
            E_old = energies[-1]
            E_same = self.energy(new, st.active, st.cov)  # same active set and pairs as E_old
            if E_same > E_old:  # the linearisation overshot: keep the better iterate
                stop = "energy"
                break
            st = new
            energies.append(self.energy(st))
            decrease = (E_old - E_same) / E_old if E_old > 0 else 0.0
            if move < tol:
                stop = "move"
                break
            if decrease < self.energy_tolerance:
                stop = "energy"
                break
            eta = min(self.cg_forcing, max(self.cg_forcing_min, decrease))
        return FlipFlop(st, energies, stop, move, cg_total, it, evaluations)

    def score(self, st: _State, spacing: float) -> float:
        """Truncated energy of a state, comparable across active sets: ``E_def`` plus ``alpha`` times
        ``min(f^2, (prune_distance spacing)^2)`` over all vertices (a pruned vertex counts the cap)
        and the coverage term."""
        tau2 = (self.prune_distance * spacing) ** 2
        f2 = np.minimum(st.f * st.f, tau2)
        f2[~st.active] = tau2
        E = self.alpha * float(f2.sum()) + st.E_def
        if st.cov is not None:
            E += self.alpha * st.cov.energy(st.V)
        return E
