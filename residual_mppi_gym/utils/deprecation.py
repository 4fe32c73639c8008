"""Old import paths that keep working, with a ``DeprecationWarning`` naming where the name went.

A module whose contents moved keeps only a module-level ``__getattr__`` made by :func:`moved`;
``from old import name`` then returns the object from the new module and warns once per
access. The new module is imported on first access only, so an old path never takes part in
an import circle, and nothing inside the package imports an old path (``tests/test_layers.py``
checks both).

Example:
    >>> import warnings
    >>> __getattr__ = moved("old.place", "residual_mppi_gym.errors", {"CorruptFileError"})
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     error = __getattr__("CorruptFileError")
    >>> error.__name__, str(caught[0].message)
    ('CorruptFileError', 'old.place.CorruptFileError moved to residual_mppi_gym.errors.CorruptFileError; import it from there')
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Iterable
from typing import Any


def moved(old: str, new: str, names: Iterable[str] | None = None) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``old`` that forwards ``names`` to module ``new``, warning.

    Args:
        old: The old module's name (``__name__``).
        new: The module the names live in now.
        names: The names that moved; ``None``: every name of ``new`` but dunders.

    Returns:
        ``__getattr__(name)``: ``getattr(new, name)`` after a ``DeprecationWarning`` saying
        ``"<old>.<name> moved to <new>.<name>"``; ``AttributeError`` for any other name.
    """
    wanted = None if names is None else frozenset(names)

    def __getattr__(name: str) -> Any:
        if name.startswith("__") or (wanted is not None and name not in wanted):
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        module = importlib.import_module(new)
        if not hasattr(module, name):
            raise AttributeError(f"module {old!r} has no attribute {name!r}")
        warnings.warn(f"{old}.{name} moved to {new}.{name}; import it from there", DeprecationWarning, stacklevel=2)
        return getattr(module, name)

    return __getattr__
