"""A package's public names imported from its modules on first use (PEP 562).

Importing such a package loads none of its modules: ``import transplant``
and ``import transplant.io`` stay cheap, and the command-line jobs start
fast. A name is imported once, on its first look-up, and is a plain
attribute after that.
"""

from __future__ import annotations

import sys
from typing import Callable


def lazy_names(package: str, api: dict[str, str]) -> tuple[Callable[[str], object], Callable[[], list]]:
    """The module-level ``__getattr__`` and ``__dir__`` of ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    api : dict
        Public name -> the module of the package (relative to it) that
        defines it.

    Returns
    -------
    (__getattr__, __dir__)

    Examples
    --------
    In a package's ``__init__.py``::

        _API = {"read_mesh": "meshio"}
        __getattr__, __dir__ = lazy_names(__name__, _API)
    """

    def __getattr__(name: str):
        try:
            module = api[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        # the built-in import, not importlib: importing the package stays as light as it can be
        value = getattr(__import__(f"{package}.{module}", fromlist=[name]), name)
        setattr(sys.modules[package], name, value)  # later look-ups are plain attribute reads
        return value

    def __dir__() -> list:
        return sorted(set(vars(sys.modules[package])) | set(api))

    return __getattr__, __dir__
