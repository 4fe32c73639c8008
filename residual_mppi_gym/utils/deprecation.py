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
from collections.abc import Callable, Iterable, Mapping
from typing import Any


def moved(old: str, new: str | Mapping[str, Iterable[str] | None], names: Iterable[str] | None = None) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``old`` that forwards ``names`` to module ``new``, warning.

    Args:
        old: The old module's name (``__name__``).
        new: The module the names live in now; or, when they went to several, a mapping of
            module -> its names (``None``: any other name), tried in order.
        names: The names that moved to ``new`` (a module name); ``None``: every name of ``new``
            but dunders.

    Returns:
        ``__getattr__(name)``: ``getattr(new, name)`` after a ``DeprecationWarning`` saying
        ``"<old>.<name> moved to <new>.<name>"``; ``AttributeError`` for any other name.
    """
    if isinstance(new, str):
        new = {new: names}
    targets = [(module, None if wanted is None else frozenset(wanted)) for module, wanted in new.items()]

    def __getattr__(name: str) -> Any:
        if not name.startswith("__"):
            for target, wanted in targets:
                if wanted is not None and name not in wanted:
                    continue
                module = importlib.import_module(target)
                if hasattr(module, name):
                    message = f"{old}.{name} moved to {target}.{name}; import it from there"
                    warnings.warn(message, DeprecationWarning, stacklevel=2)
                    return getattr(module, name)
        raise AttributeError(f"module {old!r} has no attribute {name!r}")

    return __getattr__
