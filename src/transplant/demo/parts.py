"""A dissimilar demo pair with ground truth: a horse-like source onto an elephant-like target.

The creatures of :mod:`transplant.demo.animation` are of one kind and differ only in
proportions and detail. This module builds a pair that differs the way real
characters do (paper Sec. 4: "when transferring the gallop animation of a
horse model onto a dachshund, the steps must be scaled such that they match
the short legs of the dog"): both are quadrupeds standing Y up and facing
+Z, made of the same kinds of parts (body, neck, head, four two-bone legs,
tail), but the target has other limb proportions (shorter, thicker legs, a
larger head, a thin tail) and a part the source lacks: a long trunk hanging
from the head.

Shape. Every part is a bone, a segment whose radius varies linearly from
its first to its last point (a round cone); the surface is the zero set of
the exponential smooth union ``F = -k log sum_b exp(-d_b / k)`` of the
bones' distances ``d_b``, extracted by marching cubes on a regular grid and
remeshed isotropically to the requested vertex count (closed, manifold,
genus 0).

Skinning and motion. A vertex is bound to the bones by weights
``w_b ~ exp(-(d_b - min d) / sigma)`` (``sigma`` a fraction of the local
radius, weights below 1% dropped and renormalised) and moved by linear blend
skinning. :class:`Gait` gives every bone of a kind (``leg_fl_upper``,
``neck``, ...) a local rotation about its first point as a function of time
(a walk: legs swinging in a diagonal-pair rhythm with bending knees, a
nodding neck, a swaying tail) plus a rigid motion of the whole creature.
The same joint rotations are applied to each creature's own skeleton by
forward kinematics, which is the ground truth of the transplant: the source
animation transplanted onto the target should give the target's own walk.
The trunk has no joint rotation (the source has nothing to transfer onto
it): in the truth it follows the head rigidly.

Parts. Every vertex carries the set of parts (:func:`part_of`: body, head
with neck, each leg, tail, trunk) whose summed skinning weight exceeds
``part_threshold`` (:attr:`PartsDemo.source_parts`,
:attr:`PartsDemo.target_parts`), which tells whether a binding (Sec. 4.2)
ties a target vertex to a source triangle of the same part.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Sec. 4 (transplanting onto a differently proportioned character).
Magnenat-Thalmann, Laperrière & Thalmann 1988, "Joint-dependent local
deformations for hand animation and object grasping" (linear blend skinning).
Lorensen & Cline 1987, "Marching cubes", SIGGRAPH.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

__all__ = [
    "Bone", "Skeleton", "Gait", "PartsDemo", "part_of", "quadruped", "skeleton_mesh", "skin", "without", "make_parts_demo",
    "write_parts_demo",
]


@dataclass(frozen=True)
class Bone:
    """One part of a creature: a round cone from ``a`` to ``b``.

    Attributes
    ----------
    name : str
        Unique name; its kind (the name without a trailing ``_2``, ...) selects
        the joint rotation of :class:`Gait`.
    parent : int
        Index of the parent bone, -1 for the root.
    a, b : (3,) tuple of float
        First point (the joint the bone turns about) and last point.
    ra, rb : float
        Radii at ``a`` and ``b``.
    """

    name: str
    parent: int
    a: tuple
    b: tuple
    ra: float
    rb: float


@dataclass(frozen=True)
class Skeleton:
    """Bones of a creature and the smoothing of their union.

    Attributes
    ----------
    bones : tuple of Bone
        Parents precede their children.
    blend : float
        ``k`` of the smooth union (absolute length).
    """

    bones: tuple
    blend: float = 0.04

    def __post_init__(self):
        names = [b.name for b in self.bones]
        if len(set(names)) != len(names):
            raise ValueError(f"bone names must be unique, got {names}")
        for i, b in enumerate(self.bones):
            if not (-1 <= b.parent < i):
                raise ValueError(f"bone {b.name!r}: parent {b.parent} must be -1 or an earlier bone")
            if not (b.ra > 0 and b.rb > 0):
                raise ValueError(f"bone {b.name!r}: radii must be positive, got {b.ra}, {b.rb}")
        if not self.blend > 0:
            raise ValueError(f"blend={self.blend} must be positive")

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.bones]

    def distances(self, X: np.ndarray) -> np.ndarray:
        """Distances (n, nb) of points ``X`` (n, 3) to every bone's round cone (negative inside)."""
        X = np.asarray(X, dtype=np.float64)
        out = np.empty((len(X), len(self.bones)))
        for j, bone in enumerate(self.bones):
            a, b = np.asarray(bone.a, dtype=np.float64), np.asarray(bone.b, dtype=np.float64)
            ab = b - a
            t = np.clip((X - a) @ ab / float(ab @ ab), 0.0, 1.0)
            out[:, j] = np.linalg.norm(X - a - t[:, None] * ab, axis=1) - (bone.ra + t * (bone.rb - bone.ra))
        return out

    def field(self, X: np.ndarray) -> np.ndarray:
        """Smooth-union distance ``-k log sum_b exp(-d_b / k)`` (n,) at points ``X`` (n, 3)."""
        D = self.distances(X)
        m = D.min(axis=1)
        return m - self.blend * np.log(np.exp(-(D - m[:, None]) / self.blend).sum(axis=1))

    def weights(self, X: np.ndarray, sharpness: float = 0.35, floor: float = 0.01) -> np.ndarray:
        """Skinning weights (n, nb) of surface points ``X`` (n, 3), rows summing to 1.

        ``w_b ~ exp(-(d_b - min_b d_b) / sigma)`` with ``sigma = sharpness``
        times the radius of the nearest bone at the point's projection;
        weights below ``floor`` are dropped.
        """
        D = self.distances(X)
        near = D.argmin(axis=1)
        radius = np.empty(len(X))
        for j, bone in enumerate(self.bones):
            sel = near == j
            radius[sel] = 0.5 * (bone.ra + bone.rb)
        W = np.exp(-(D - D.min(axis=1, keepdims=True)) / (sharpness * radius[:, None]))
        W /= W.sum(axis=1, keepdims=True)
        W[W < floor] = 0.0
        return W / W.sum(axis=1, keepdims=True)

    def pose(self, rotations: dict, rigid: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Global bone transforms by forward kinematics.

        Parameters
        ----------
        rotations : dict of str to (3, 3) float64
            Local rotation of a bone kind about its first point (missing
            kinds: identity).
        rigid : ((3, 3), (3,)) float64
            Rotation and translation applied to the whole creature last.

        Returns
        -------
        R : (nb, 3, 3) float64
        t : (nb, 3) float64
            Bone ``b`` maps a rest point ``x`` to ``R[b] x + t[b]``.
        """
        nb = len(self.bones)
        R = np.empty((nb, 3, 3))
        t = np.empty((nb, 3))
        for j, bone in enumerate(self.bones):
            L = rotations.get(_kind(bone.name), np.eye(3))
            a = np.asarray(bone.a, dtype=np.float64)
            # local: rotate about the joint a (rest coordinates)
            Rl, tl = L, a - L @ a
            if bone.parent < 0:
                R[j], t[j] = Rl, tl
            else:
                p = bone.parent
                R[j], t[j] = R[p] @ Rl, R[p] @ tl + t[p]
        Rg, tg = rigid
        return np.einsum("ab,nbc->nac", Rg, R), t @ Rg.T + tg


def without(skeleton: Skeleton, part: str) -> Skeleton:
    """``skeleton`` without the bones of ``part`` (:func:`part_of`), parents re-indexed.

    Raises
    ------
    ValueError
        When a remaining bone hangs from a removed one, or nothing is removed.
    """
    names = skeleton.names
    kept = [b for b in skeleton.bones if part_of(b.name) != part]
    if len(kept) == len(names):
        raise ValueError(f"the skeleton has no part {part!r}; its parts are {sorted({part_of(n) for n in names})}")
    new = [b.name for b in kept]
    out = []
    for b in kept:
        if b.parent >= 0 and names[b.parent] not in new:
            raise ValueError(f"bone {b.name!r} hangs from the removed part {part!r}")
        out.append(replace(b, parent=-1 if b.parent < 0 else new.index(names[b.parent])))
    return Skeleton(tuple(out), skeleton.blend)


def skin(skeleton: Skeleton, V: np.ndarray, W: np.ndarray, rotations: dict, rigid=None) -> np.ndarray:
    """Linear blend skinning: rest vertices ``V`` (n, 3) with weights ``W`` (n, nb) posed by ``rotations``.

    ``rotations`` and ``rigid`` as in :meth:`Skeleton.pose` (``rigid``
    default: none). Returns (n, 3).
    """
    rigid = (np.eye(3), np.zeros(3)) if rigid is None else rigid
    R, t = skeleton.pose(rotations, rigid)
    per_bone = np.einsum("bij,nj->nbi", R, V) + t[None]
    return np.einsum("nb,nbi->ni", W, per_bone)


def _kind(name: str) -> str:
    """A bone's kind: its name without a trailing ``_<digit>`` (segments of one chain share a kind)."""
    head, _, tail = name.rpartition("_")
    return head if head and tail.isdigit() else name


def part_of(name: str) -> str:
    """The part a bone belongs to: ``'head'`` for the neck and head, ``'leg_fl'`` for both bones of that
    leg, ``'trunk'`` for every trunk bone, else the bone's name."""
    if name in ("neck", "head"):
        return "head"
    if name.startswith("leg_"):
        return name.rsplit("_", 1)[0]
    return _kind(name)


def _rotation(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def quadruped(kind: str = "horse") -> Skeleton:
    """The skeleton of a demo quadruped, Y up, facing +Z, feet on ``y = 0``.

    Parameters
    ----------
    kind : {'horse', 'elephant'}
        ``'horse'``: long thin legs, a long neck, a small head, a long tail.
        ``'elephant'``: a heavier body on short thick legs, a short neck, a
        large head, a long trunk (four bones hanging from the snout almost to the ground) and a
        thin short tail.

    Returns
    -------
    Skeleton
    """
    if kind == "horse":
        body_len, body_r, leg_len, leg_r, hip_w = 1.3, 0.30, 1.1, 0.085, 0.17
        neck = ((0.0, 0.25, 0.0), (0.0, 0.55, 0.30), 0.16, 0.11)
        head = ((0.0, 0.0, 0.0), (0.0, -0.12, 0.32), 0.12, 0.08)
        tail = ((0.0, 0.0, 0.0), (0.0, -0.35, -0.30), 0.06, 0.035)
        trunk = None
    elif kind == "elephant":
        body_len, body_r, leg_len, leg_r, hip_w = 1.25, 0.42, 0.75, 0.14, 0.22
        neck = ((0.0, 0.20, 0.0), (0.0, 0.32, 0.20), 0.24, 0.20)
        head = ((0.0, 0.0, 0.0), (0.0, -0.08, 0.22), 0.22, 0.14)
        tail = ((0.0, 0.0, 0.0), (0.0, -0.30, -0.12), 0.035, 0.025)
        trunk = [
            ((0.0, -0.10, 0.10), 0.085, 0.07),
            ((0.0, -0.35, 0.05), 0.07, 0.055),
            ((0.0, -0.35, -0.02), 0.055, 0.045),
            ((0.0, -0.20, -0.06), 0.045, 0.035),
        ]
    else:
        raise ValueError(f"kind={kind!r}: use 'horse' or 'elephant'")
    y = leg_len + 0.6 * body_r  # height of the body's axis
    z = 0.5 * body_len
    bones = [Bone("body", -1, (0.0, y, -z), (0.0, y, z), body_r, 1.05 * body_r)]
    shoulder = np.array([0.0, y + 0.2 * body_r, z])
    nb_a = shoulder + neck[0]
    nb_b = shoulder + neck[1]
    bones.append(Bone("neck", 0, tuple(nb_a), tuple(nb_b), neck[2], neck[3]))
    hb = nb_b + head[1]
    bones.append(Bone("head", 1, tuple(nb_b), tuple(hb), head[2], head[3]))
    if trunk is not None:
        p, parent = hb, 2
        for i, (step, ra, rb) in enumerate(trunk):
            q = p + np.asarray(step)
            bones.append(Bone(f"trunk_{i}", parent, tuple(p), tuple(q), ra, rb))
            p, parent = q, len(bones) - 1
    tail_a = np.array([0.0, y + 0.3 * body_r, -z - 0.5 * body_r])
    bones.append(Bone("tail", 0, tuple(tail_a), tuple(tail_a + tail[1]), tail[2], tail[3]))
    for end, zz in (("f", z - 0.6 * body_r * 0.5), ("b", -z + 0.6 * body_r * 0.5)):
        for side, xx in (("l", hip_w), ("r", -hip_w)):
            top = np.array([xx, y - 0.35 * body_r, zz])
            knee = np.array([xx, leg_len * 0.5, zz + (0.03 if end == "f" else -0.03)])
            foot = np.array([xx, leg_r * 0.8, zz])
            bones.append(Bone(f"leg_{end}{side}_upper", 0, tuple(top), tuple(knee), 1.35 * leg_r, leg_r))
            bones.append(Bone(f"leg_{end}{side}_lower", len(bones) - 1, tuple(knee), tuple(foot), leg_r, 0.85 * leg_r))
    return Skeleton(tuple(bones), blend=0.25 * leg_r)


@dataclass(frozen=True)
class Gait:
    """A walk cycle as joint rotations of bone kinds, plus a rigid motion.

    Time ``tau`` runs from 0 (rest) to 1 over the sequence; angles in
    radians. The amplitudes rise smoothly from 0 over the first
    ``ramp`` of the sequence, so frame 0 is the rest pose.

    Attributes
    ----------
    cycles : float
        Walk cycles over the sequence.
    hip, knee : float
        Swing of the upper legs about the lateral (x) axis and the bend of
        the lower legs (always backwards, in the swing phase).
    neck, tail : float
        Nod of the neck (about x) and sway of the tail (about y).
    rotation : float
        Turn of the whole creature about ``y`` reached at the end.
    translation : (3,) tuple
        Translation of the whole creature reached at the end (default none:
        a walk on the spot; the right stride of a creature with other legs
        is not the source's).
    ramp : float
    """

    cycles: float = 1.5
    hip: float = np.deg2rad(24.0)
    knee: float = np.deg2rad(30.0)
    neck: float = np.deg2rad(10.0)
    tail: float = np.deg2rad(20.0)
    rotation: float = np.deg2rad(15.0)
    translation: tuple = (0.0, 0.0, 0.0)
    ramp: float = 0.25

    def rotations(self, tau: float) -> dict:
        """Local rotations (3, 3) per bone kind at time ``tau``."""
        amp = _smooth(min(1.0, tau / self.ramp)) if self.ramp > 0 else 1.0
        ph = 2.0 * np.pi * self.cycles * tau
        out = {}
        # diagonal pairs move together (a trot): fl with br, fr with bl
        for leg, phase in (("fl", 0.0), ("br", 0.0), ("fr", np.pi), ("bl", np.pi)):
            out[f"leg_{leg}_upper"] = _rotation((1, 0, 0), -amp * self.hip * np.sin(ph + phase))
            bend = amp * self.knee * max(0.0, np.sin(ph + phase + 0.5 * np.pi))
            out[f"leg_{leg}_lower"] = _rotation((1, 0, 0), bend if leg[0] == "b" else -bend)
        out["neck"] = _rotation((1, 0, 0), amp * self.neck * np.sin(ph))
        out["tail"] = _rotation((0, 1, 0), amp * self.tail * np.sin(0.5 * ph))
        return out

    def rigid(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """Rotation (3, 3) and translation (3,) of the whole creature at ``tau``."""
        w = _smooth(tau)
        return _rotation((0, 1, 0), w * self.rotation), w * np.asarray(self.translation, dtype=np.float64)


def _smooth(x: float) -> float:
    x = min(max(float(x), 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@dataclass
class PartsDemo:
    """The dissimilar demo pair (see the module docstring).

    Attributes
    ----------
    source_faces : (m, 3) int64
    source_frames : (T, n, 3) float64
        The horse-like source walking; frame 0 is the rest pose.
    target_faces : (mt, 3) int64
    target_rest : (nt, 3) float64
        The elephant-like target at rest (frame 0's pose).
    target_frames : (T, nt, 3) float64
        Ground truth of the transplant: the same walk on the target's skeleton.
    source_weights, target_weights : (n, nb), (nt, nbt) float64
        Skinning weights over each creature's own bones.
    source_skeleton, target_skeleton : Skeleton
    gait : Gait
    part_threshold : float
    """

    source_faces: np.ndarray
    source_frames: np.ndarray
    target_faces: np.ndarray
    target_rest: np.ndarray
    target_frames: np.ndarray
    source_weights: np.ndarray
    target_weights: np.ndarray
    source_skeleton: Skeleton = field(repr=False)
    target_skeleton: Skeleton = field(repr=False)
    gait: Gait = field(repr=False)
    part_threshold: float = 0.1

    @property
    def n_frames(self) -> int:
        return int(self.source_frames.shape[0])

    def _parts(self, W: np.ndarray, names: list[str]) -> list[frozenset]:
        groups = sorted({part_of(n) for n in names})
        G = np.zeros((len(names), len(groups)))
        G[np.arange(len(names)), [groups.index(part_of(n)) for n in names]] = 1.0
        return [frozenset(groups[j] for j in np.flatnonzero(row > self.part_threshold)) for row in W @ G]

    @property
    def source_parts(self) -> list[frozenset]:
        """Per source vertex, the parts (:func:`part_of`) whose summed weight exceeds ``part_threshold``."""
        return self._parts(self.source_weights, self.source_skeleton.names)

    @property
    def target_parts(self) -> list[frozenset]:
        """Per target vertex, the parts (:func:`part_of`) whose summed weight exceeds ``part_threshold``."""
        return self._parts(self.target_weights, self.target_skeleton.names)

    def source_triangle_parts(self) -> list[frozenset]:
        """Per source triangle, the union of its corners' parts."""
        P = self.source_parts
        return [P[a] | P[b] | P[c] for a, b, c in self.source_faces]

    def unmatched_target_vertices(self) -> np.ndarray:
        """Target vertices (sorted indices) all of whose parts the source lacks (the trunk)."""
        have = {part_of(n) for n in self.source_skeleton.names}
        return np.array([i for i, p in enumerate(self.target_parts) if not (p & have)], dtype=np.int64)


def skeleton_mesh(skeleton: Skeleton, vertices: int, resolution: int = 90) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of a skeleton's surface: marching cubes of its field, remeshed isotropically.

    Parameters
    ----------
    skeleton : Skeleton
    vertices : int
        Approximate vertex count of the result.
    resolution : int
        Marching-cubes cells along the longest side of the bounding box.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
        A closed, outward-oriented triangle mesh.
    """
    import igl

    from ..tracking.template import _remesh, edge_length_for, largest_component

    lo = np.min([np.minimum(b.a, b.b) - max(b.ra, b.rb) for b in skeleton.bones], axis=0) - 3 * skeleton.blend
    hi = np.max([np.maximum(b.a, b.b) + max(b.ra, b.rb) for b in skeleton.bones], axis=0) + 3 * skeleton.blend
    h = float((hi - lo).max()) / resolution
    n = np.ceil((hi - lo) / h).astype(int) + 1
    axes = [lo[i] + h * np.arange(n[i]) for i in range(3)]
    gz, gy, gx = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    GV = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    S = skeleton.field(GV)
    V, F, _ = igl.marching_cubes(S, GV, int(n[0]), int(n[1]), int(n[2]), 0.0)
    V, F = largest_component(np.asarray(V), np.asarray(F, dtype=np.int64))
    # marching cubes of a field negative inside gives inward triangles here: orient outward
    a = V[F[:, 0]]
    vol = np.einsum("ij,ij->i", a, np.cross(V[F[:, 1]] - a, V[F[:, 2]] - a)).sum()
    if vol < 0:
        F = F[:, [0, 2, 1]]
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    target = edge_length_for(float(area), int(vertices))
    Vr, _ = _remesh(V, F, target, 3)
    target *= np.sqrt(len(Vr) / float(vertices))
    Vr, Fr = _remesh(V, F, target, 10)
    return np.asarray(Vr), np.asarray(Fr, dtype=np.int64)


def _animate(skeleton: Skeleton, V: np.ndarray, W: np.ndarray, gait: Gait, taus: np.ndarray) -> np.ndarray:
    """Linear blend skinning of rest vertices ``V`` (n, 3) with weights ``W`` over ``taus``, (T, n, 3)."""
    return np.stack([skin(skeleton, V, W, gait.rotations(float(t)), gait.rigid(float(t))) for t in taus])


def make_parts_demo(
    n_frames: int = 24,
    source_vertices: int = 3000,
    target_vertices: int = 6000,
    *,
    resolution: int = 90,
    gait: Gait | None = None,
) -> PartsDemo:
    """Build the dissimilar pair: a walking horse-like source and the elephant-like target with its truth.

    Parameters
    ----------
    n_frames : int
        Frames ``T`` (at least 1); frame 0 is the rest pose.
    source_vertices, target_vertices : int
        Approximate vertex counts after remeshing (at least 300).
    resolution : int
        Marching-cubes cells along the longest side of each creature's box.
    gait : Gait, optional
        The walk; default :class:`Gait`.

    Returns
    -------
    PartsDemo

    Raises
    ------
    ValueError
        Fewer than one frame or 300 vertices, or a resolution below 30.
    """
    if int(n_frames) < 1:
        raise ValueError(f"n_frames={n_frames} must be at least 1")
    if min(int(source_vertices), int(target_vertices)) < 300:
        raise ValueError(f"source_vertices={source_vertices}, target_vertices={target_vertices}: use at least 300 each")
    if int(resolution) < 30:
        raise ValueError(f"resolution={resolution} is too coarse for the legs; use at least 30")
    gait = Gait() if gait is None else gait
    src, tgt = quadruped("horse"), quadruped("elephant")
    Vs, Fs = skeleton_mesh(src, int(source_vertices), int(resolution))
    Vt, Ft = skeleton_mesh(tgt, int(target_vertices), int(resolution))
    Ws, Wt = src.weights(Vs), tgt.weights(Vt)
    taus = np.arange(int(n_frames)) / max(int(n_frames) - 1, 1)
    frames_s = _animate(src, Vs, Ws, gait, taus)
    frames_t = _animate(tgt, Vt, Wt, gait, taus)
    return PartsDemo(Fs, frames_s, Ft, frames_t[0].copy(), frames_t, Ws, Wt, src, tgt, gait)


def write_parts_demo(out_dir, d: PartsDemo) -> None:
    """Write the pair as an animation data set: ``source/{frame}.ply``, ``target.ply``, ``target_truth/{frame}.ply``.

    The layout is what a workflow dataset with ``animation: source/{frame}.ply``
    and ``target: target.ply`` reads.
    """
    from pathlib import Path

    from .animation import frame_names
    from ..io.meshio import write_mesh

    out = Path(out_dir)
    for name, V, T in zip(frame_names(d.n_frames), d.source_frames, d.target_frames):
        write_mesh(out / "source" / f"{name}.ply", V, d.source_faces)
        write_mesh(out / "target_truth" / f"{name}.ply", T, d.target_faces)
    write_mesh(out / "target.ply", d.target_rest, d.target_faces)
