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
                             (:mod:`transplant.implicit.hrbf`)
:func:`build_template`       the template mesh from the first scan
                             (:mod:`transplant.tracking.template`)
:class:`Tracker`             Sec. 2: the template tracked frame by frame,
                             ``Tracker.step`` (:mod:`transplant.tracking`)
:func:`track_sequence`       Sec. 2: a whole sequence of implicits at once
:func:`register`             Sec. 3: the reference frame registered onto a target,
                             giving M_R (:mod:`transplant.registration.register`)
:class:`DeformationTransfer` Sec. 4.1: deformation transfer onto M_R, set up once,
                             ``transfer`` per frame (what ``transplant retarget``
                             runs; :mod:`transplant.transfer.retarget`)
:func:`retarget`             Sec. 4.1: a whole animation at once (one
                             :class:`DeformationTransfer`)
:func:`bind`                 Sec. 4.2: the driving vertices V_C bound to M_R
                             (:mod:`transplant.transfer.binding`)
:class:`TargetTransfer`      Sec. 4.2: the target moved by V_C, set up once,
                             ``frame`` per frame (what ``transplant transplant``
                             runs; :mod:`transplant.transfer.target`)
:func:`transfer_animation`   Sec. 4.2: a whole retargeted animation at once
:func:`export_animation`     animation files: OBJ, PC2, MDD, USD, glTF
                             (:mod:`transplant.export.animation`)
:func:`run`                  the whole workflow on a capture and a target, returning
                             the result paths (:class:`RunResult`; :mod:`transplant.cli.run`)
:func:`read_mesh`,           meshes and point clouds (:mod:`transplant.io.meshio`)
:func:`write_mesh`,
:func:`read_points`
``*Settings``                one frozen dataclass of settings per stage, passed as
                             ``settings=`` (:mod:`transplant.settings`)
===========================  =====================================================

No public name is the name of a subpackage: ``transplant.register`` and
``transplant.run`` are the functions, their modules are
:mod:`transplant.registration.register` and :mod:`transplant.cli.run`.
Should a subpackage ever get a public name's name, importing it leaves
the public name in place (:class:`_Package`).

Examples
--------
>>> import transplant
>>> transplant.RegisterSettings().max_steps
20
"""

import sys

from ._util.lazy import lazy_names

__version__ = "0.1.0"

#: public name -> the module that defines it (relative to this package)
_API = {
    "HRBF": "implicit.hrbf",
    "build_template": "tracking.template",
    "Tracker": "tracking",
    "track_sequence": "tracking",
    "register": "registration.register",
    "DeformationTransfer": "transfer.retarget",
    "retarget": "transfer.retarget",
    "bind": "transfer.binding",
    "TargetTransfer": "transfer.target",
    "transfer_animation": "transfer.target",
    "export_animation": "export.animation",
    "read_mesh": "io.meshio",
    "write_mesh": "io.meshio",
    "read_points": "io.meshio",
    "run": "cli.run",
    "RunResult": "cli.run",
    "RunError": "cli.run",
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


__getattr__, __dir__ = lazy_names(__name__, _API)


class _Package(type(sys)):
    """The package module: a public name that is also a submodule's name stays the public name.

    Importing a submodule binds it as an attribute of its package; were a
    subpackage named like a public name, that would replace the public name
    once any code imported the subpackage. The submodule stays in
    ``sys.modules``.
    """

    def __setattr__(self, name: str, value) -> None:
        if isinstance(value, type(sys)) and name in _API:
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
