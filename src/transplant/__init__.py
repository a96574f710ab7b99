"""transplant: animation transplantation from range scans onto a target mesh.

An implementation of Süßmuth, Zollhöfer & Greiner, "Animation
Transplantation", Computer Animation and Virtual Worlds 21 (2010).

The names below are the package's public API, one entry point per stage of
the paper; everything else is reached through its module. They are
imported on first use (PEP 562), so ``import transplant`` loads none of the
numerical libraries and the command-line jobs start fast.

===========================  =====================================================
name                         what it is (module)
===========================  =====================================================
:class:`HRBF`                Eq. 1: the implicit f_P of one scan, ``HRBF.fit(P, N)``
                             (:mod:`transplant.hrbf`)
:func:`build_template`       the template mesh from the first scan
                             (:mod:`transplant.template`)
:class:`Tracker`             Sec. 2: the template tracked frame by frame,
                             ``Tracker.step`` (:mod:`transplant.tracking`)
:func:`track_sequence`       Sec. 2: a whole sequence of implicits at once
:func:`register`             Sec. 3: the reference frame registered onto a target,
                             giving M_R (:mod:`transplant.register`)
:class:`DeformationTransfer` Sec. 4.1: deformation transfer onto M_R, set up once,
                             ``transfer`` per frame (what ``transplant retarget``
                             runs; :mod:`transplant.deformation_transfer`)
:func:`retarget`             Sec. 4.1: a whole animation at once (one
                             :class:`DeformationTransfer`)
:func:`bind`                 Sec. 4.2: the driving vertices V_C bound to M_R
                             (:mod:`transplant.binding`)
:class:`TargetTransfer`      Sec. 4.2: the target moved by V_C, set up once,
                             ``frame`` per frame (what ``transplant transplant``
                             runs; :mod:`transplant.transfer`)
:func:`transfer_animation`   Sec. 4.2: a whole retargeted animation at once
:func:`export_animation`     animation files: OBJ, PC2, MDD, USD, glTF
                             (:mod:`transplant.export`)
:func:`run`                  the whole workflow on a capture and a target, returning
                             the result paths (:class:`RunResult`; :mod:`transplant.run`)
:func:`read_mesh`,           meshes and point clouds (:mod:`transplant.io`)
:func:`write_mesh`,
:func:`read_points`
``*Settings``                one frozen dataclass of settings per stage, passed as
                             ``settings=`` (:mod:`transplant.settings`)
===========================  =====================================================

Two names are also the names of modules. ``transplant.register`` is always
the function: the module is reached with ``from transplant.register import
...`` (``import transplant.register as m`` gives the function too).
``transplant.transfer`` is the module; its entry points are
``transplant.TargetTransfer`` and ``transplant.transfer_animation``.

Examples
--------
>>> import transplant
>>> transplant.RegisterSettings().max_steps
20
"""

import sys

__version__ = "0.1.0"

#: public name -> the module that defines it (relative to this package)
_API = {
    "HRBF": "hrbf",
    "build_template": "template",
    "Tracker": "tracking",
    "track_sequence": "tracking",
    "register": "register",
    "DeformationTransfer": "deformation_transfer",
    "retarget": "deformation_transfer",
    "bind": "binding",
    "TargetTransfer": "transfer",
    "transfer_animation": "transfer",
    "export_animation": "export",
    "read_mesh": "io",
    "write_mesh": "io",
    "read_points": "io",
    "run": "run",
    "RunResult": "run",
    "RunError": "run",
    **dict.fromkeys(
        [
            "CaptureSettings",
            "DemoSettings",
            "HrbfSettings",
            "TemplateSettings",
            "TrackSettings",
            "RegisterSettings",
            "RetargetSettings",
            "TransplantSettings",
            "ExportSettings",
        ],
        "settings",
    ),
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use (PEP 562)."""
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    # (the built-in import, not importlib: importing the package stays as light as it can be)
    value = getattr(__import__(f"{__name__}.{module}", fromlist=[name]), name)
    globals()[name] = value  # later look-ups are plain attribute reads
    return value


def __dir__() -> list:
    return sorted(set(globals()) | set(_API))


class _Package(type(sys)):
    """The package module: a public name that is also a submodule's name stays the public name.

    Importing a submodule binds it as an attribute of its package; for
    ``register`` that would replace the function once any code imported
    :mod:`transplant.register`. The submodule stays in ``sys.modules``.
    """

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, type(sys)) and _API.get(name) == name:
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
