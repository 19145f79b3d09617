"""``KeyedModule``: a TensorDict module whose keys live in an ``_AcceptedKeys`` dataclass.

The non-loss consumers (:class:`~marl_manip.nash.NashValueOperator`, the GT-RL policies) declare
their keys the way TorchRL losses do and share one ``tensor_keys`` / ``set_keys`` here.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Self

from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["KeyedModule"]


class KeyedModule(TensorDictModuleBase):
    """Base of a module with an ``_AcceptedKeys`` dataclass and ``set_keys``.

    A subclass declares ``_AcceptedKeys``, gives :meth:`_sync_keys` (its ``in_keys`` and
    ``out_keys`` from ``tensor_keys``) and calls :meth:`_reset_keys` at the end of ``__init__``.

    Examples:
        >>> from dataclasses import dataclass
        >>> class Copy(KeyedModule):
        ...     @dataclass
        ...     class _AcceptedKeys:
        ...         source: NestedKey = "x"
        ...         target: NestedKey = "y"
        ...     def __init__(self):
        ...         super().__init__()
        ...         self._reset_keys()
        ...     def _sync_keys(self):
        ...         keys = self.tensor_keys
        ...         self.in_keys, self.out_keys = [keys.source], [keys.target]
        >>> Copy().set_keys(source="obs").in_keys
        ['obs']
        >>> Copy().set_keys(sauce="obs")
        Traceback (most recent call last):
        ...
        ValueError: 'sauce' is not a key of Copy; valid: ['source', 'target']
    """

    @dataclass
    class _AcceptedKeys:
        """No keys; a subclass declares its own."""

    default_keys = _AcceptedKeys

    @property
    def tensor_keys(self):
        """The keys in use (an ``_AcceptedKeys`` instance)."""
        return self._tensor_keys

    def set_keys(self, **kwargs: NestedKey) -> Self:
        """Points the module at other keys, e.g. ``set_keys(action="a")``.

        Raises:
            ValueError: an unknown key name (the valid names are listed).
        """
        valid = [f.name for f in fields(self._AcceptedKeys)]
        for name, key in kwargs.items():
            if name not in valid:
                raise ValueError(f"{name!r} is not a key of {type(self).__name__}; valid: {valid}")
            setattr(self._tensor_keys, name, key)
        self._sync_keys()
        return self

    def _reset_keys(self) -> None:
        """Sets the default keys (``_AcceptedKeys()``) and syncs ``in_keys``/``out_keys``."""
        self._tensor_keys = self._AcceptedKeys()
        self._sync_keys()

    def _sync_keys(self) -> None:
        raise NotImplementedError
