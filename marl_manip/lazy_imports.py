"""Public names of a package imported on first use, so that importing the package (or one of its
light submodules, e.g. a config) does not import torch, TorchRL or MuJoCo.

A package lists where each of its names lives and assigns the two returned functions to its
``__getattr__`` and ``__dir__`` (PEP 562): ``from pkg import Name`` and ``pkg.Name`` import the
submodule that defines ``Name`` the first time it is read, and the name is then an ordinary
attribute of the package.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping

__all__ = ["lazy_attributes"]


def lazy_attributes(
    package: str, sources: Mapping[str, tuple[str, ...]]
) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """A package's ``__getattr__`` and ``__dir__`` that import its names on first use.

    Args:
        package: the package's ``__name__``.
        sources: submodule (relative to ``package``) -> the names it defines.

    Example:
        >>> getattr_, dir_ = lazy_attributes("json", {"decoder": ("JSONDecodeError",)})
        >>> getattr_("JSONDecodeError").__name__, "JSONDecodeError" in dir_()
        ('JSONDecodeError', True)
    """
    where = {name: f"{package}.{module}" for module, names in sources.items() for name in names}

    def __getattr__(name: str) -> object:
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(where[name]), name)
        setattr(sys.modules[package], name, value)  # read directly from now on
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
