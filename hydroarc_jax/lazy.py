"""Packages whose public names are imported on first use (PEP 562 module ``__getattr__``).

Why: importing JAX costs about a second, and the layers that only read settings, check a
command line or export gains need none of it. A package lists its public names and the
submodule of each; a name is imported when first asked for and then cached in the package.
"""

from __future__ import annotations

import importlib
import sys
from typing import Callable, Mapping


def lazy_exports(package: str, table: Mapping[str, str],
                 submodules: bool = False) -> tuple[Callable, Callable]:
    """``(__getattr__, __dir__)`` for ``package``: ``table`` maps a public name to the
    submodule (relative to the package) that defines it. ``submodules=True`` also lets
    ``package.mod`` import the submodule ``mod`` (as an eager ``import package`` once did)."""

    def __getattr__(name):
        namespace = vars(sys.modules[package])
        if name in table:
            value = getattr(importlib.import_module(f".{table[name]}", package), name)
            namespace[name] = value
            return value
        if submodules:
            try:
                return importlib.import_module(f".{name}", package)
            except ModuleNotFoundError as e:
                if e.name != f"{package}.{name}":
                    raise
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(table))

    return __getattr__, __dir__
