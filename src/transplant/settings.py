"""Settings of every stage: one frozen dataclass per stage, the one source of truth.

Each field holds its default, its allowed values (a JSON-Schema fragment) and
its description. An object checks its values when it is built
(:meth:`_Settings.__post_init__`): a value outside its fragment, or a number
that is not finite, is refused with the key and the allowed values named, so
the algorithms that take the object need no range checks of their own. The
command-line stages build their settings object from the ``--params`` JSON
with :meth:`_Settings.from_params`, which also rejects unknown keys. The
workflow's config schema (``workflow/schemas/config.schema.yaml``) is
generated from these classes by ``scripts/gen_schema.py``
(:func:`config_schema`: the stage sections, merged into the hand-written
``workflow/schemas/config.base.yaml``); ``tests/test_settings.py`` checks
that the committed schema is the generated one.

The algorithms take the object, and their options from it only: each
stage's entry point (``HRBF.fit``, ``build_template``, ``Tracker``,
``register``, ``DeformationTransfer``, ``TargetTransfer``,
``export_animation``, ``demo.write_demo_dataset``, ``capture.convert``) is
decorated with :func:`takes_settings`, which gives it a ``settings=``
keyword (the class's defaults when it is left out) and refuses a setting
passed as a keyword, so each default lives in its class alone. One option
changed is a changed object::

    s = RegisterSettings(max_steps=30)
    register(V_src, F_src, V_tgt, F_tgt, settings=s)                             # s's values
    register(V_src, F_src, V_tgt, F_tgt, settings=dataclasses.replace(s, k=6))  # s's values, k=6
    register(V_src, F_src, V_tgt, F_tgt)                                         # RegisterSettings()
    register(V_src, F_src, V_tgt, F_tgt, k=6)                                    # TypeError naming RegisterSettings
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import inspect
import math
from dataclasses import dataclass
from typing import Any, Callable, ClassVar

#: Keys of a stage's config section that steer the workflow, not the algorithm.
WORKFLOW_KEYS = ("frames_per_job",)


def setting(default: Any, schema: dict, description: str):
    """A settings field: ``default``, allowed values as a JSON-Schema fragment, and a description.

    A mutable default (a dict or list) is copied for every instance.
    """
    metadata = {"schema": schema, "description": description}
    if isinstance(default, (dict, list)):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def default_of(f: dataclasses.Field) -> Any:
    """The default value of a settings field."""
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def _is_default(f: dataclasses.Field, value: Any) -> bool:
    """Whether ``value`` is field ``f``'s default, of the default's own type."""
    default = default_of(f)
    return type(value) is type(default) and value == default


def _plain(value: Any) -> Any:
    """``value`` with NumPy scalars and arrays as Python numbers and lists (what the schema fragments describe)."""
    if type(value).__module__ == "numpy" and hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _finite(value: Any) -> bool:
    """Whether every number in ``value`` (a plain value, list or mapping) is finite."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(map(_finite, value))
    if isinstance(value, dict):
        return all(map(_finite, value.values()))
    return True


@dataclass(frozen=True)
class _Settings:
    """Base of the per-stage settings: every value checked when built, construction from JSON."""

    stage: ClassVar[str] = ""

    def __post_init__(self):
        """Check every value that is not its field's default against the field's schema fragment.

        Raises
        ------
        ValueError
            Naming the key (``stage.key``), the value and the allowed values,
            when a value is outside its fragment or is a number that is not
            finite (NaN or infinite: the fragments bound numbers, and NaN and
            infinity pass such bounds or compare false).
        """
        # defaults need no check (and a job given only defaults does not import jsonschema)
        changed = [(f, getattr(self, f.name)) for f in dataclasses.fields(self) if not _is_default(f, getattr(self, f.name))]
        if not changed:
            return
        import jsonschema

        for f, value in changed:
            plain = _plain(value)
            if not (_finite(plain) and jsonschema.Draft202012Validator(f.metadata["schema"]).is_valid(plain)):
                from ._util.messages import allowed, short

                raise ValueError(
                    f"setting {self.stage}.{f.name} has bad value {short(value)}{'' if _finite(plain) else ' (not finite)'}; "
                    f"allowed: {allowed(f.metadata['schema'])}"
                )

    @classmethod
    def from_params(cls, params: dict | None):
        """The settings given by ``params`` (a stage's config section), every other key at its default.

        Raises
        ------
        ValueError
            An unknown key (naming it and the known ones) or a value outside
            its allowed values (naming the key, the value and what is allowed;
            see :meth:`__post_init__`).
        """
        params = dict(params or {})
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(params) - set(fields))
        if unknown:
            raise ValueError(
                f"unknown setting(s) {', '.join(map(repr, unknown))} for stage {cls.stage!r}; "
                f"known settings: {', '.join(fields)}"
            )
        return cls(**params)

    def kwargs(self, drop: tuple[str, ...] = WORKFLOW_KEYS) -> dict:
        """The settings as a dict of their values by key (workflow keys left out)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in drop}


def takes_settings(cls: type[_Settings]) -> Callable:
    """Decorator: tie an entry point to its settings class ``cls``, whose object gives every option.

    The function (or ``__init__``) has a keyword-only ``settings`` parameter
    (default None) and no parameter named after a field of ``cls``: each
    option has its default in ``cls`` only. The wrapper passes ``cls()`` for
    ``settings=None`` and marks the function with ``settings_class = cls``.

    Parameters
    ----------
    cls : type
        The stage's settings class, e.g. :class:`TrackSettings`.

    Raises
    ------
    TypeError
        At decoration, when the function has no keyword-only ``settings=None``
        parameter or a parameter named after a field of ``cls``; at a call,
        when a keyword named after a field of ``cls`` is passed (naming the
        class: the options have one way in).

    Notes
    -----
    The wrapper raises ``ValueError`` when ``settings`` is not a ``cls``
    object, naming the class expected and how to build one.
    """
    fields = {f.name for f in dataclasses.fields(cls)}

    def decorate(func: Callable) -> Callable:
        params = inspect.signature(func).parameters
        clash = sorted(fields & set(params))
        own = params.get("settings")
        if clash or own is None or own.kind is not inspect.Parameter.KEYWORD_ONLY or own.default is not None:
            raise TypeError(
                f"{func.__qualname__} cannot take {cls.__name__}: "
                + (f"{', '.join(clash)} must be fields of it only, not parameters" if clash
                   else "it needs a keyword-only parameter settings=None")
            )

        @functools.wraps(func)
        def wrapper(*args, settings: _Settings | None = None, **kwargs):
            options = sorted(fields & set(kwargs))
            if options:
                raise TypeError(
                    f"{func.__qualname__} takes its options from a transplant.settings.{cls.__name__} only: pass "
                    f"settings={cls.__name__}({options[0]}=...) instead of the keyword(s) {', '.join(options)}"
                )
            if settings is None:
                settings = cls()
            elif not isinstance(settings, cls):
                raise ValueError(
                    f"{func.__qualname__}: settings must be a transplant.settings.{cls.__name__}, got "
                    f"{type(settings).__name__}; build one with {cls.__name__}(...) or settings.for_stage({cls.stage!r}, params)"
                )
            return func(*args, settings=settings, **kwargs)

        wrapper.settings_class = cls
        return wrapper

    return decorate


def schema_section(cls: type[_Settings]) -> dict:
    """``{key: {..., "default": ..., "description": ...}}``: the config schema's properties ``cls`` implies."""
    return {
        f.name: {**f.metadata["schema"], "default": default_of(f), "description": f.metadata["description"]}
        for f in dataclasses.fields(cls)
    }


#: The marker of ``workflow/schemas/config.base.yaml`` that :func:`config_schema` replaces by a stage's settings.
SETTINGS_MARK = "$settings"


def config_schema(base: dict) -> dict:
    """The workflow's config schema: ``base`` with every stage's settings merged in.

    In ``base`` (the hand-written part, ``workflow/schemas/config.base.yaml``),
    a mapping ``{"$settings": stage, ...}`` becomes the stage's section: an
    object of the class's description whose properties are
    :func:`schema_section`'s, no other key allowed, the mapping's other keys
    (e.g. ``default: {}``) kept. A key ``"$settings"`` among the keys of a
    mapping is replaced, in its place, by the stage's properties (the
    capture keys of a dataset entry).

    Parameters
    ----------
    base : dict
        The schema without the stages' settings.

    Returns
    -------
    dict
        A new schema; ``base`` is not changed.

    Raises
    ------
    KeyError
        A ``$settings`` marker naming no stage of :data:`STAGES`.
    """
    if isinstance(base, list):
        return [config_schema(v) for v in base]
    if not isinstance(base, dict):
        return copy.deepcopy(base)
    if isinstance(base.get(SETTINGS_MARK), str) and set(base) - {SETTINGS_MARK} <= {"default"}:
        cls = STAGES[base[SETTINGS_MARK]]
        extra = {k: copy.deepcopy(v) for k, v in base.items() if k != SETTINGS_MARK}
        return {"description": inspect.getdoc(cls), "type": "object", "additionalProperties": False, **extra,
                "properties": schema_section(cls)}
    out = {}
    for key, value in base.items():
        if key == SETTINGS_MARK:
            out.update(schema_section(STAGES[value]))
        else:
            out[key] = config_schema(value)
    return out


@dataclass(frozen=True)
class DemoSettings(_Settings):
    """Generate the synthetic demo data set (procedural animation, virtual range scans, target) with these settings."""

    stage: ClassVar[str] = "demo"

    seed: int = setting(
        0,
        {"type": "integer"},
        "Seed of every random choice of the generator and scanner.",
    )
    n_frames: int = setting(
        40,
        {"type": "integer", "minimum": 2},
        "Number of animation frames.",
    )
    source_vertices: int = setting(
        3000,
        {"type": "integer", "minimum": 200},
        "Approximate vertex count of the scanned source object.",
    )
    target_factor: float = setting(
        3.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Target vertex count as a multiple of the source's.",
    )
    cameras: int = setting(
        2,
        {"type": "integer", "minimum": 1, "maximum": 3},
        "Number of virtual pinhole cameras of the range scanner.",
    )
    noise: float = setting(
        0.001,
        {"type": "number", "minimum": 0},
        "Depth noise of the scanner as a fraction of the bounding-box diagonal.",
    )
    extra_targets: dict = setting(
        {},
        {"type": "object", "additionalProperties": {"type": "number", "exclusiveMinimum": 0}},
        "More targets to generate besides the first (named target): name -> vertex count as a multiple of the source's. Each is the target creature triangulated anew, with its own ground truth, transplanted from the same reconstruction.",
    )
    capture: str = setting(
        "points",
        {"enum": ["points", "depth"]},
        "What the virtual scanner gives the workflow: `points` (one PLY point cloud with normals per frame) or `depth` (16-bit PNG depth images per camera and frame with a cameras JSON, fused by the capture stage as a real depth capture is).",
    )


@dataclass(frozen=True)
class HrbfSettings(_Settings):
    """Per-frame hierarchical Hermite RBF fit of the signed distance f_P (paper Eq. 1)."""

    stage: ClassVar[str] = "hrbf"

    frames_per_job: int | str = setting(
        "auto",
        {"anyOf": [{"type": "integer", "minimum": 1}, {"const": "auto"}]},
        "Frames fitted by one job (each job pays the Python start-up once); auto: about 4 jobs, at least 10 frames a job.",
    )
    normals_k: int = setting(
        12,
        {"type": "integer", "minimum": 3},
        "Neighbours used to estimate normals of scans that have none.",
    )
    voxel: float | None = setting(
        0.004,
        {"type": ["number", "null"], "minimum": 0, "exclusiveMaximum": 1},
        "Edge of the grid in which points and normals are averaged before the fit, as a fraction of the scan's bounding-box diagonal, when its occupied voxels hold 2 or more points on average (dense scans shrink to what this resolution needs; sparser scans and 0 or null fit every point).",
    )
    levels: int | None = setting(
        None,
        {"type": ["integer", "null"], "minimum": 1},
        "Number of levels of the hierarchy; null: as many as make the coarsest spacing at least base_spacing.",
    )
    support: float = setting(
        4.0,
        {"type": "number", "exclusiveMinimum": 1},
        "Kernel support radius in level spacings (about 4 keeps f near the signed distance up to 3 spacings off the surface; the work grows with its square).",
    )
    ratio: float = setting(
        2.0,
        {"type": "number", "exclusiveMinimum": 1},
        "Spacing ratio between consecutive levels (each level corrects what its parent could not resolve).",
    )
    regularization: float = setting(
        1e-06,
        {"type": "number", "minimum": 0},
        "Relative Tikhonov term added to every level's diagonal: about 1e-6 interpolates, 0.1 to 1 smooths noisy data.",
    )
    solver: str = setting(
        "auto",
        {"type": "string", "enum": ["auto", "cholmod", "cg"]},
        "Linear solver of the per-level systems: sparse Cholesky (cholmod), block-Jacobi preconditioned conjugate gradients (cg), or auto (cg for levels of more than 2000 centres, cholmod below).",
    )
    base_spacing: float | None = setting(
        None,
        {"type": ["number", "null"], "exclusiveMinimum": 0},
        "Centre spacing of the coarsest level, in the points' unit; null: half the bounding-box diagonal.",
    )
    finest_spacing: float | None = setting(
        None,
        {"type": ["number", "null"], "exclusiveMinimum": 0},
        "Centre spacing of the finest level, in the points' unit (coarser levels multiply it by ratio); null: four mean nearest-neighbour spacings of the points fitted.",
    )


@dataclass(frozen=True)
class TemplateSettings(_Settings):
    """Template reconstruction from the first scan (screened Poisson, trimming, uniform remeshing)."""

    stage: ClassVar[str] = "template"

    target_vertices: int = setting(
        3000,
        {"type": "integer", "minimum": 100},
        "Approximate vertex count after uniform remeshing (ignored when edge_length is set).",
    )
    edge_length: float | None = setting(
        None,
        {"type": ["number", "null"]},
        "Target edge length of the uniform remeshing as a fraction of the first scan's bounding-box diagonal (overrides target_vertices).",
    )
    poisson_depth: int = setting(
        8,
        {"type": "integer", "minimum": 4, "maximum": 12},
        "Octree depth of the screened Poisson reconstruction.",
    )
    trim_spacings: float = setting(
        3.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Faces farther than this many mean point spacings from any scan point are removed.",
    )
    remesh_iterations: int = setting(
        10,
        {"type": "integer", "minimum": 1},
        "Iterations of the isotropic explicit remeshing.",
    )


@dataclass(frozen=True)
class TrackSettings(_Settings):
    """Template tracking through every frame (paper Sec. 2)."""

    stage: ClassVar[str] = "track"

    frames_per_job: int | str = setting(
        "auto",
        {"anyOf": [{"type": "integer", "minimum": 1}, {"const": "auto"}]},
        "Consecutive frames tracked by one job (the chain of jobs is kept under 200 long by growing this when needed); auto: about 4 jobs, at least 10 frames a job.",
    )
    alpha: float = setting(
        1.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Weight of the distance term E_dist against the ARAP term E_def (paper Eq. 3; the paper's 1.0).",
    )
    max_iterations: int = setting(
        8,
        {"type": "integer", "minimum": 1},
        "Cap on flip-flop iterations per frame (the paper: usually 3-5; 8 holds fast motion, whose frames use them all).",
    )
    tolerance: float = setting(
        0.0001,
        {"type": "number", "exclusiveMinimum": 0},
        "Stop when the largest vertex movement between iterations falls below this fraction of the bounding-box diagonal.",
    )
    energy_tolerance: float = setting(
        0.001,
        {"type": "number", "minimum": 0},
        "Also stop when the relative decrease of E between iterations falls below this (0: no energy test).",
    )
    prune_distance: float = setting(
        3.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Prune a vertex's data term when its pseudo-correspondence lies farther than this many mean scan spacings from the scan.",
    )
    prune_angle: float = setting(
        45.0,
        {"type": "number", "exclusiveMinimum": 0, "maximum": 180},
        "Prune a vertex's data term when its normal and the distance gradient differ by more than this angle (degrees).",
    )
    solver: str = setting(
        "pcg",
        {"type": "string", "enum": ["pcg", "cholesky"]},
        "Linear solver of Eq. 5: conjugate gradients preconditioned by the once-factorised Laplacian system (pcg), or a CHOLMOD refactorisation of the full 3n system per iteration (cholesky, the exact reference).",
    )
    cg_tolerance: float = setting(
        1e-05,
        {"type": "number", "exclusiveMinimum": 0},
        "Tightest relative residual of the inner conjugate-gradient solves.",
    )
    cg_max_iterations: int = setting(
        30,
        {"type": "integer", "minimum": 1},
        "Cap on conjugate-gradient iterations per solve.",
    )
    cg_forcing: float = setting(
        0.1,
        {"type": "number", "minimum": 0, "exclusiveMaximum": 1},
        "Loosest relative residual of the inner solves early in a frame (inexact Newton forcing term; 0 solves every system to cg_tolerance).",
    )
    cg_forcing_min: float = setting(
        0.05,
        {"type": "number", "minimum": 0},
        "Tightest relative residual the forcing term asks of the inner solves late in a frame, unless cg_tolerance is reached first (0: it follows the energy decrease down).",
    )
    rigid_iterations: int = setting(
        0,
        {"type": "integer", "minimum": 0},
        "Point-to-plane rigid pre-alignment steps per frame (0 = off).",
    )
    rigid_samples: int = setting(
        4000,
        {"type": "integer", "minimum": 6},
        "Vertices sampled by the rigid pre-alignment (at least the 6 unknowns of a rigid motion).",
    )
    coarse: str = setting(
        "auto",
        {"type": "string", "enum": ["auto", "graph", "none"]},
        "Coarse stage per frame for large inter-frame motion: a deformation-graph registration (Sec. 3) before the flip-flop, on the frames that need it (auto: the frames whose start, the prediction or the previous result, has more than coarse_fraction of its vertices off the scan), on every frame (graph), or never (none, the paper's Sec. 2).",
    )
    coarse_threshold: float = setting(
        1.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Distance in scan spacings beyond which a starting vertex counts as off the frame. A frame whose median |f| at the starting vertices exceeds it is far: the coarse stage registers it with the full w_dist schedule instead of the quick run.",
    )
    coarse_fraction: float = setting(
        0.05,
        {"type": "number", "minimum": 0, "exclusiveMaximum": 1},
        "Fraction of the starting vertices outside the scan's holes that may be off the frame (farther than coarse_threshold spacings) for the start to fit it: a previous result that fits is the start without a prediction, and with coarse: auto a frame whose start fits skips the coarse stage.",
    )
    coarse_nodes: int | None = setting(
        None,
        {"type": ["integer", "null"], "minimum": 5},
        "Deformation-graph nodes of the coarse stage, at most the template's vertex count (null is 100).",
    )
    coarse_samples: int | None = setting(
        2000,
        {"type": ["integer", "null"], "minimum": 1},
        "Vertices sampled for the coarse stage's data term.",
    )
    coarse_retry: float = setting(
        0.04,
        {"type": "number", "minimum": 0, "maximum": 1},
        "When the quick coarse run leaves this fraction more of its data vertices in the hole test than the previous frame's result had, the frame is registered again with the full schedule (1 never retries).",
    )
    coverage: float = setting(
        1.0,
        {"type": "number", "minimum": 0},
        "Weight of a scan-to-mesh point-to-plane term (each scan point against the tangent plane of its nearest vertex) relative to the paper's distance term; 0 is the paper's one-sided energy, 1 the default. A deviation from the paper: the one-sided distance cannot see a mesh that leaves part of the scan uncovered, so where a body is stretched the template slides along its own axis instead. It costs about a third more time per frame and needs the HRBF's scan points.",
    )
    coverage_angle: float = setting(
        90.0,
        {"type": "number", "exclusiveMinimum": 0, "maximum": 180},
        "The coverage term drops a pair whose vertex normal and scan gradient differ by more than this angle (degrees; 90 keeps all but opposite-facing pairs).",
    )
    coverage_samples: int | None = setting(
        None,
        {"type": ["integer", "null"], "minimum": 1},
        "Scan points used by the coverage term per frame (an evenly spread subset; null uses the template's vertex count).",
    )
    recover: float = setting(
        2.0,
        {"anyOf": [{"const": 0}, {"type": "number", "minimum": 1}]},
        "When a frame's final energy exceeds this many times the previous frame's, the frame is registered again with the full schedule from the previous pose and from the template, and the result with the lowest truncated energy is kept (0 never does).",
    )
    predict: bool = setting(
        True,
        {"type": "boolean"},
        "Start a frame that the previous result does not fit (coarse_fraction) from a constant-velocity prediction (the last motion as rigid motions of the coarse stage's graph nodes, applied once more) instead of the previous frame (the paper). A deviation from the paper for fast motion.",
    )
    check_residual: float = setting(
        2.5,
        {"anyOf": [{"const": 0}, {"type": "number", "minimum": 1}]},
        "A frame fails its check when its residual (RMS distance of the vertices with scan support to the scan, in scan spacings) exceeds this many times the median of the last good frames' (0: no residual test).",
    )
    check_holes: float = setting(
        0.05,
        {"type": "number", "exclusiveMinimum": 0, "maximum": 1},
        "A frame fails its check when its share of template vertices without scan support (the hole test) exceeds the last good frames' median by more than this (1: no holes test).",
    )
    check_uncovered: float = setting(
        0.02,
        {"type": "number", "exclusiveMinimum": 0, "maximum": 1},
        "A frame fails its check when its share of scan points farther than prune_distance spacings from the tracked surface exceeds the last good frames' median by more than this (1: no coverage test).",
    )
    check_window: int = setting(
        10,
        {"type": "integer", "minimum": 1},
        "Number of last good frames whose medians are the check's baseline.",
    )
    repair: bool = setting(
        True,
        {"type": "boolean"},
        "Register a frame that fails its check again (from the previous pose and from the template, the full coarse schedule, as the recovery does) before the chain moves on; a frame that still fails is listed in Table 1.",
    )


@dataclass(frozen=True)
class RegisterSettings(_Settings):
    """Robust deformable registration of the reference frame onto the target (paper Sec. 3)."""

    stage: ClassVar[str] = "register"

    n_nodes: int | None = setting(
        None,
        {"type": ["integer", "null"], "minimum": 4},
        "Number of deformation-graph nodes; null chooses clip(n/30, 100, 600) for n source vertices.",
    )
    node_spacing: float | None = setting(
        None,
        {"type": ["number", "null"], "exclusiveMinimum": 0},
        "Node spacing as a fraction of the bounding-box diagonal of the target mapped into the source's frame by the pre-alignment (overrides n_nodes).",
    )
    k: int = setting(
        4,
        {"type": "integer", "minimum": 1},
        "Each vertex blends its k nearest nodes (weights from the (k+1)-th).",
    )
    w_rot: float = setting(
        10.0,
        {"type": "number", "minimum": 0},
        "Weight of the rigidity term Rot. The paper uses 1 in its own (unstated) units; coordinates here are scaled by the target's bounding-box diagonal, where 1 lets the graph slide along the surface and 10 does not.",
    )
    w_con: float = setting(
        30.0,
        {"type": "number", "minimum": 0},
        "Weight of the consistency term Con (the paper's 10, in its own unit). In the diagonal-normalised unit 30 keeps the coarse stage to the large-scale deformation.",
    )
    w_dist_start: float = setting(
        0.0078125,
        {"type": "number", "exclusiveMinimum": 0},
        "Initial weight of the distance term (1/128; multiplied by w_dist_factor every Gauss-Newton step).",
    )
    w_dist_factor: float = setting(
        4.0,
        {"type": "number", "minimum": 1},
        "Growth of the distance weight per Gauss-Newton step (the paper, after Li et al. 2008, doubles it; 4 reaches the top weight in 7 steps instead of 13).",
    )
    w_dist_max: float = setting(
        32.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Upper bound of the distance weight (the paper's 32).",
    )
    max_steps: int = setting(
        20,
        {"type": "integer", "minimum": 1},
        "Cap on Gauss-Newton steps of the coarse stage.",
    )
    tolerance: float = setting(
        0.001,
        {"type": "number", "exclusiveMinimum": 0},
        "Stop the coarse stage at the top weight once the relative energy decrease falls below this.",
    )
    prune_distance: float = setting(
        3.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Prune correspondences whose pseudo-correspondence is farther than this many target spacings from the target points.",
    )
    prune_angle: float = setting(
        45.0,
        {"type": "number", "exclusiveMinimum": 0, "maximum": 180},
        "Prune correspondences whose normals differ by more than this angle (degrees).",
    )
    final_warp: bool = setting(
        True,
        {"type": "boolean"},
        "Refine the coarse registration with the Sec. 2 tracker against the target.",
    )
    warp_alpha: float = setting(
        1.0,
        {"type": "number", "exclusiveMinimum": 0},
        "alpha of the final warp (paper Eq. 3).",
    )
    warp_iterations: int = setting(
        5,
        {"type": "integer", "minimum": 1},
        "Cap on flip-flop iterations of the final warp (the paper reports 3-5).",
    )
    warp_tolerance: float = setting(
        0.0001,
        {"type": "number", "exclusiveMinimum": 0},
        "Convergence tolerance of the final warp (largest move over the diagonal).",
    )
    data_samples: int | None = setting(
        None,
        {"type": ["integer", "null"], "minimum": 1},
        "Vertices sampled for the coarse stage's data term; null uses 10 per node.",
    )
    damping: float = setting(
        0.0001,
        {"type": "number", "minimum": 0},
        "Initial Levenberg damping of the Gauss-Newton steps.",
    )
    coarse_prune_spacing: str = setting(
        "target",
        {"type": "string", "enum": ["target", "coarser"]},
        "Unit of the coarse stage's hole test: the target's mean point spacing (the paper's rule), or the larger of the target's and the source's.",
    )
    coarse_levels_skip: int | str = setting(
        "auto",
        {"anyOf": [{"type": "integer", "minimum": 0}, {"const": "auto"}]},
        "The coarse stage fits the target's HRBF without its finest levels (a smoothed target), so the source's small-scale detail does not lock onto the target's different detail; the final warp uses the full HRBF. auto leaves out as many levels as keep the truncated zero set within the hole test at the target's own points (a fixed count suits some targets only: a coarse target has few levels to spare).",
    )
    w_reverse: float = setting(
        1.0,
        {"type": "number", "minimum": 0},
        "Weight of the target-to-source term (evenly spread target samples pulled onto their nearest deformed source vertex, point-to-plane; not in the paper). It makes a smaller source cover the whole target. 0: the paper's energy.",
    )
    reverse_samples: int | None = setting(
        None,
        {"type": ["integer", "null"], "minimum": 1},
        "Target samples of the target-to-source term and of coarse_levels_skip: auto; null uses data_samples.",
    )
    projection_steps: int = setting(
        3,
        {"type": "integer", "minimum": 1},
        "Newton steps onto the zero set for the pseudo-correspondences of the coarse stage's hole test (1: the paper's first-order estimate, which misses the surface when the source is far and prunes valid correspondences on dense targets).",
    )
    w_landmark: float = setting(
        1000.0,
        {"type": "number", "minimum": 0},
        "Weight of a target's landmarks (its landmarks: pairs, soft point-to-point constraints of the coarse stage, not in the paper) at every coarse step, in the diagonal-normalised unit; the distance term's weight per vertex grows from w_dist_start to w_dist_max, so the landmarks steer the early steps and the data decides at the end.",
    )
    two_way: float | None = setting(
        1.5,
        {"type": ["number", "null"], "minimum": 1},
        "Two-way correspondence test of the coarse stage (not in the paper): a source vertex is not pulled to its closest target point when another part of the deformed source lies more than this many times nearer to that point (plus one target spacing), e.g. a hand beside the hip pulled onto the hip. null: off.",
    )


@dataclass(frozen=True)
class RetargetSettings(_Settings):
    """Deformation transfer of the animation onto the registered reference (paper Sec. 4.1)."""

    stage: ClassVar[str] = "retarget"

    frames_per_job: int | str = setting(
        "auto",
        {"anyOf": [{"type": "integer", "minimum": 1}, {"const": "auto"}]},
        "Frames retargeted by one job; auto: about 4 jobs, at least 1000 frames a job (a frame costs little, and its result does not depend on the chunking).",
    )


@dataclass(frozen=True)
class TransplantSettings(_Settings):
    """Transfer of the retargeted animation onto the target mesh (paper Sec. 4.2)."""

    stage: ClassVar[str] = "transplant"

    frames_per_job: int | str = setting(
        "auto",
        {"anyOf": [{"type": "integer", "minimum": 1}, {"const": "auto"}]},
        "Frames transferred by one job (each job warm-starts frame by frame); auto: about 4 jobs, at least 20 frames a job.",
    )
    max_iterations: int = setting(
        6,
        {"type": "integer", "minimum": 1},
        "Cap on ARAP (flip-flop) iterations per frame.",
    )
    tolerance: float = setting(
        0.0001,
        {"type": "number", "exclusiveMinimum": 0},
        "Stop when the RMS vertex step between iterations falls below this fraction of the target's size (its bounding-box diagonal in its principal frame, which does not change when the target is turned).",
    )
    rotation_steps: int = setting(
        2,
        {"type": "integer", "minimum": 1},
        "Newton steps of the per-vertex rotation fit in each local step (warm-started from the previous rotations).",
    )


@dataclass(frozen=True)
class ExportSettings(_Settings):
    """Animation files for other programs (OBJ + PC2/MDD point caches, USD, glTF), written for the reconstructed source and for every target."""

    stage: ClassVar[str] = "export"

    fps: float = setting(
        25.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Frames per second of the exported animations.",
    )
    up_axis: str = setting(
        "Y",
        {"type": "string", "enum": ["Y", "Z"]},
        "The data's up axis; USD records it, glTF (always +Y up) is turned to it.",
    )
    meters_per_unit: float = setting(
        1.0,
        {"type": "number", "exclusiveMinimum": 0},
        "Size of one unit of the data in metres; USD records it, glTF positions are scaled by it.",
    )
    formats: list = setting(
        ["obj", "pc2", "mdd", "usd", "glb"],
        {"type": "array", "minItems": 1, "uniqueItems": True, "items": {"enum": ["obj", "pc2", "mdd", "usd", "glb", "glb-pca", "abc"]}},
        "Files to write: obj (rest.obj), pc2 (animation.pc2), mdd (animation.mdd), usd (animation.usdc), glb (animation.glb, one morph target per frame), glb-pca (animation-pca.glb, a truncated basis of morph targets), abc (animation.abc, Alembic written by Blender: needs the bpy module or a blender executable with Alembic).",
    )
    start_frame: float = setting(
        0.0,
        {"type": "number"},
        "Frame number of the first frame in PC2 and USD (0: frame k plays at Blender's scene frame k).",
    )
    pca_components: int = setting(
        16,
        {"type": "integer", "minimum": 1},
        "Morph targets of glb-pca (the most it uses when pca_rms_tolerance is set).",
    )
    pca_rms_tolerance: float | None = setting(
        None,
        {"type": ["number", "null"], "exclusiveMinimum": 0},
        "If set, glb-pca uses the fewest morph targets whose RMS vertex error is at most this fraction of the rest mesh's bounding-box diagonal.",
    )


@dataclass(frozen=True)
class CaptureSettings(_Settings):
    """How a dataset's capture is read: the frames used, and the crop, unit and up axis that bring its scans into the pipeline's frame."""

    stage: ClassVar[str] = "capture"

    crop: list | None = setting(
        None,
        {"type": ["array", "null"], "minItems": 2, "maxItems": 2,
         "items": {"type": "array", "minItems": 3, "maxItems": 3, "items": {"type": "number"}}},
        "Keep only the scan points inside this box, [[x0, y0, z0], [x1, y1, z1]], in the scan files' own coordinates and unit (for depth images: the world coordinates of the camera poses); null keeps every point.",
    )
    unit: str | None = setting(
        None,
        {"enum": ["mm", "cm", "m", "in", None]},
        "Unit of the scan files' coordinates; the scans are scaled to the export's unit (export.meters_per_unit metres). null: no scaling.",
    )
    up_axis: str | None = setting(
        None,
        {"enum": ["X", "Y", "Z", "-X", "-Y", "-Z", None]},
        "Up direction of the scan files' coordinates; the scans are turned so that it becomes the export's up_axis. null: no turn.",
    )
    frames: list | None = setting(
        None,
        {"type": ["array", "null"], "minItems": 2, "maxItems": 2, "items": {"type": ["string", "integer"]}},
        "First and last frame to use, [first, last], both included (frame names, or numbers of numbered frames); null uses every frame found.",
    )
    stride: int = setting(
        1,
        {"type": "integer", "minimum": 1},
        "Use every stride-th frame from the first one used.",
    )


#: stage name -> its settings class
STAGES: dict[str, type[_Settings]] = {
    cls.stage: cls
    for cls in (
        DemoSettings, HrbfSettings, TemplateSettings, TrackSettings, RegisterSettings, RetargetSettings, TransplantSettings,
        ExportSettings, CaptureSettings,
    )
}


def for_stage(stage: str, params: dict | None = None) -> _Settings:
    """The settings object of ``stage`` (a key of :data:`STAGES`) from ``params``.

    Examples
    --------
    >>> for_stage("transplant", {"max_iterations": 8}).kwargs()
    {'max_iterations': 8, 'tolerance': 0.0001, 'rotation_steps': 2}
    """
    return STAGES[stage].from_params(params)
