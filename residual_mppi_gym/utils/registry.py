"""The registry of objects a file may name by ``"module:qualname"`` without ``trusted=True``.

A reward or model class is registered where it is defined, with the :func:`registered` decorator;
:mod:`residual_mppi_gym.trust` looks names up here (importing only the modules :data:`PROVIDERS`
lists). This module imports nothing of the package: the modules it lists import it.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, TypeVar

#: The purposes a file may name an object for: a reward, a parameter-free model class, and the class that reads a
#: saved planning model (chosen by the file's format tag, :func:`residual_mppi_gym.trust.model_class`;
#: such a class carries its tag as ``FORMAT``, ``"<family>/<version>"``).
REWARD, DYNAMICS_CLASS, MODEL_FILE = "reward", "dynamics class", "model file class"

#: Per purpose, the modules that register objects for it: the only modules imported for an untrusted file.
PROVIDERS: dict[str, tuple[str, ...]] = {
    REWARD: (
        "residual_mppi_gym.rewards.pendulum",
        "residual_mppi_gym.rewards.mujoco",
        "residual_mppi_gym.rewards.maze",
        "residual_mppi_gym.racing.rewards",
    ),
    DYNAMICS_CLASS: ("residual_mppi_gym.dynamics.analytic",),
    MODEL_FILE: ("residual_mppi_gym.dynamics.ensemble", "residual_mppi_gym.racing.split"),
}

REGISTRY: dict[str, dict[str, Any]] = {purpose: {} for purpose in PROVIDERS}

T = TypeVar("T")


def registered(purpose: str) -> Callable[[T], T]:
    """Decorator: a function or class a file may name for ``purpose`` without ``trusted=True``.

    Args:
        purpose: :data:`REWARD`, :data:`DYNAMICS_CLASS` or :data:`MODEL_FILE`.

    Raises:
        ValueError: an unknown purpose, or a module that :data:`PROVIDERS` does not list for it
            (add it there: that list is what an untrusted file may make the package import).
        TypeError: neither a function nor a class, or one that cannot be named from another
            process (a lambda, a local).
    """
    if purpose not in PROVIDERS:
        raise ValueError(f"purpose must be one of {sorted(PROVIDERS)}, got {purpose!r}")

    def register(obj: T) -> T:
        if not (inspect.isfunction(obj) or inspect.isclass(obj)):
            raise TypeError(f"only functions and classes are registered, got a {type(obj).__name__}")
        module, qualname = obj.__module__, obj.__qualname__
        if "<" in qualname or "." in qualname:
            raise TypeError(f"{module}:{qualname} is not a module-level function or class")
        if module not in PROVIDERS[purpose]:
            raise ValueError(f"{module} registers a {purpose} but PROVIDERS[{purpose!r}] does not list it; add it there")
        REGISTRY[purpose][f"{module}:{qualname}"] = obj
        return obj

    return register
