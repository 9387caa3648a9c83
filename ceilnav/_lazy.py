"""Lazy re-exports for package ``__init__`` modules: ``import ceilnav`` stays cheap.

A package lists ``name -> "module.path"`` and gets a module ``__getattr__`` that imports the
module on first use of the name (PEP 562), plus a ``__dir__`` that lists the names.

Example:
    >>> ns = {}
    >>> ns["__getattr__"], ns["__dir__"] = lazy_exports("demo", {"sqrt": "math"})
    >>> ns["__getattr__"]("sqrt")(4.0)
    2.0
"""

from __future__ import annotations

import importlib


def lazy_exports(package: str, names: dict[str, str]):
    """(__getattr__, __dir__) for a package that re-exports ``names`` (name -> module path)."""

    def __getattr__(name: str):
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(names[name]), name)

    def __dir__():
        return sorted(names)

    return __getattr__, __dir__
