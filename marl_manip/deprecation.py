"""Deprecated public names: the old name still resolves, with a warning naming the new one.

A module keeps its renamed names importable by assigning the returned function to its
``__getattr__`` (PEP 562), which Python calls only for names the module does not define.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping

__all__ = ["renamed_attributes"]


def renamed_attributes(
    module_name: str, renames: Mapping[str, tuple[str, object]]
) -> Callable[[str], object]:
    """A module ``__getattr__`` that returns the renamed object and warns with its new name.

    Args:
        module_name: the module's ``__name__`` (quoted in the messages).
        renames: old name -> ``(new dotted name, object)``.

    Example:
        >>> import warnings
        >>> getattr_ = renamed_attributes("pkg", {"Old": ("pkg.New", int)})
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     getattr_("Old") is int, str(caught[0].message)
        (True, 'pkg.Old is deprecated; use pkg.New')
    """

    def __getattr__(name: str) -> object:
        if name not in renames:
            raise AttributeError(f"module {module_name!r} has no attribute {name!r}")
        new_name, new = renames[name]
        warnings.warn(
            f"{module_name}.{name} is deprecated; use {new_name}",
            DeprecationWarning,
            stacklevel=2,
        )
        return new

    return __getattr__
