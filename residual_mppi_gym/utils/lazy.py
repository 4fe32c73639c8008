"""Package namespaces whose public names are imported on first use (PEP 562).

A package ``__init__`` that imports every public name eagerly makes ``import package.sub`` cost
the whole package (importing ``residual_mppi_gym.planner.core`` once loaded gymnasium, SB3 and the
wrappers through the root ``__init__``). With :func:`lazy_exports`, each name is imported from its
module the first time it is read, then cached in the package's namespace.

The targets are ``"module:name"`` strings, so ``tests/test_layers.py`` counts each one as a lazy
import edge of the package that lists it. Keep the same names under ``if TYPE_CHECKING:`` for type
checkers.

Example:
    >>> __getattr__, __dir__ = lazy_exports("residual_mppi_gym", ["residual_mppi_gym.planner.config:MPPIConfig"])
    >>> __getattr__("MPPIConfig").__name__
    'MPPIConfig'
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable
from typing import Any


def lazy_exports(package: str, targets: Iterable[str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """A package's ``__getattr__`` and ``__dir__`` for names imported on first use.

    Args:
        package: The package's ``__name__``.
        targets: ``"module:name"`` of every public name.

    Returns:
        ``(__getattr__, __dir__)`` to assign in the package's ``__init__``.

    Raises:
        ValueError: a target that is not ``"module:name"``, or one name listed twice.
    """
    where: dict[str, str] = {}
    for target in targets:
        module, sep, name = target.partition(":")
        if not sep or not module or not name.isidentifier():
            raise ValueError(f"expected 'module:name' targets, got {target!r}")
        if name in where:
            raise ValueError(f"{name!r} is listed twice ({where[name]} and {module})")
        where[name] = module

    def __getattr__(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)  # the next read finds it in the namespace
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__
