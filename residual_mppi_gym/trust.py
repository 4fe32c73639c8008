"""What a file may name without ``trusted=True``: objects by registry (``"module:qualname"``), env ids.

A bundle names its rewards this way and a policy file a parameter-free model class. A file is
data anyone may have edited, so a name in it is never *walked* (``import_module`` then
``getattr`` along the qualname: that reaches whatever a module's globals hold, ``os.system``
included, and importing a module runs its code). Without ``trusted=True`` a name loads only if
it is **registered for that purpose**: the object was decorated with
:func:`~residual_mppi_gym.utils.registry.registered` in one of the modules
:data:`~residual_mppi_gym.utils.registry.PROVIDERS` lists for the purpose, and is found in the
registry under exactly ``"its.__module__:its.__qualname__"``. Only those listed modules are ever imported on
behalf of an untrusted file, and only here. ``trusted=True`` (the caller made or trusts the file) imports and
walks any path.

A saved planning model names its reader by its format tag: :func:`load_model_file` reads any of the package's
model files with the class :func:`model_class` finds for the tag among those registered for
:data:`~residual_mppi_gym.utils.registry.MODEL_FILE` (each carrying its tag as ``FORMAT``, as the racing case's
:class:`~residual_mppi_gym.racing.split.SplitStateDynamics` does), else ``MLPDynamics``. So the tag only chooses
among registered classes, and the model modules below this one name no case study.

Example:
    >>> import_object("residual_mppi_gym.rewards.pendulum:TorquePenalty", trusted=False, purpose=REWARD, source="b")
    <class 'residual_mppi_gym.rewards.pendulum.TorquePenalty'>
    >>> import_object("residual_mppi_gym.bundle:os.system", trusted=False, purpose=REWARD, source="b")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    residual_mppi_gym.errors.UntrustedFileError: refusing to import 'residual_mppi_gym.bundle:os.system' (a reward) ...
"""

from __future__ import annotations

import importlib
import os
from typing import Any

import torch

from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.utils.registry import DYNAMICS_CLASS, MODEL_FILE, PROVIDERS, REGISTRY, REWARD
from residual_mppi_gym.utils.torch_files import load_payload

__all__ = [
    "DYNAMICS_CLASS",
    "ENV_MODULES",
    "REWARD",
    "check_env_id",
    "import_object",
    "is_registered",
    "load_model_file",
    "model_class",
    "registered_names",
]

PACKAGE = "residual_mppi_gym"


def registered_names(purpose: str) -> list[str]:
    """Every ``"module:qualname"`` registered for ``purpose`` (importing its :data:`PROVIDERS`)."""
    for module in PROVIDERS[purpose]:
        importlib.import_module(module)
    return sorted(REGISTRY[purpose])


def is_registered(path: str, purpose: str) -> bool:
    """Whether ``path`` would load for ``purpose`` without ``trusted=True``."""
    module = path.partition(":")[0]
    if module not in PROVIDERS.get(purpose, ()):
        return False
    importlib.import_module(module)
    return path in REGISTRY[purpose]


def import_object(path: str, *, trusted: bool, purpose: str, source: str) -> Any:
    """The object at ``path`` (``"module:qualname"``).

    Args:
        path: ``"module:qualname"``.
        trusted: Import and walk any path (the caller made or trusts the file that names it).
        purpose: ``REWARD`` or ``DYNAMICS_CLASS`` (:mod:`residual_mppi_gym.utils.registry`):
            without ``trusted``, ``path`` must be registered for it.
        source: The file that names it, for messages.

    Raises:
        UntrustedFileError: ``path`` is not registered for ``purpose`` and ``trusted`` is not set
            (nothing outside :data:`PROVIDERS` was imported).
        CorruptFileError: it cannot be imported.
    """
    if purpose not in PROVIDERS:
        raise ValueError(f"purpose must be one of {sorted(PROVIDERS)}, got {purpose!r}")
    if not isinstance(path, str):
        raise CorruptFileError(f"{source}: expected an import path 'module:qualname' (a {purpose}), got {path!r}")
    if not trusted:
        if not is_registered(path, purpose):
            raise UntrustedFileError(
                f"refusing to import {path!r} (a {purpose}) that {source} names without trusted=True: from a file "
                f"that may have been edited, only the {purpose}s registered in {PACKAGE} load "
                f"({', '.join(registered_names(purpose))}), since importing anything else can run code; pass "
                "trusted=True only for files you made or trust"
            )
        return REGISTRY[purpose][path]
    module, _, qualname = path.partition(":")
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError, ValueError) as exc:
        raise CorruptFileError(f"{source}: {path!r} (a {purpose}) cannot be imported ({exc})") from exc
    return obj


#: Modules a file's env id may name in gymnasium's ``"module:EnvId"`` form without ``trusted=True``:
#: the package's own envs and the env packages it depends on (importing them registers their ids).
ENV_MODULES = ("residual_mppi_gym.envs", "gymnasium_robotics", "highway_env")


def check_env_id(env_id: Any, *, trusted: bool, source: str) -> str:
    """An env id from a file, refused where ``gym.make`` would import code the file chose.

    ``gym.make("somemodule:Pendulum-v1")`` imports ``somemodule`` first. Without ``trusted`` an id
    may name only a module of :data:`ENV_MODULES` that way, and the id itself must then be in
    gymnasium's registry (so ``gym.make`` runs only an entry point that installed code registered).

    Args:
        env_id: The id as the file holds it.
        trusted: Accept any id (``gym.make`` may import the module it names).
        source: The file that names it, for messages.

    Returns:
        ``env_id``.

    Raises:
        CorruptFileError: not a string, or (without ``trusted``) not a registered id.
        UntrustedFileError: (without ``trusted``) its ``module:`` part is not in :data:`ENV_MODULES`.
    """
    if not isinstance(env_id, str) or not env_id:
        raise CorruptFileError(f"{source}: expected a Gymnasium env id (a string), got {env_id!r}")
    if trusted:
        return env_id
    module, sep, name = env_id.rpartition(":")
    if sep:
        if module not in ENV_MODULES:
            raise UntrustedFileError(
                f"refusing the env id {env_id!r} that {source} names without trusted=True: gym.make would import the "
                f"module {module!r} first, which runs its code; an untrusted file may name only ids registered in "
                f"gymnasium's registry, or the modules {list(ENV_MODULES)} that way; pass trusted=True only for "
                "files you made or trust"
            )
        importlib.import_module(module)
    from gymnasium.envs.registration import registry

    if name not in registry:
        raise CorruptFileError(
            f"{source}: the env id {env_id!r} is not registered in gymnasium's registry (import the package that "
            "registers it first, or check the id)"
        )
    return env_id


def _registered_reader(fmt: str) -> type | None:
    """The registered :data:`MODEL_FILE` class whose format family (its ``FORMAT`` up to ``/``) starts ``fmt``."""
    for cls in REGISTRY[MODEL_FILE].values():
        if fmt.startswith(str(cls.FORMAT).partition("/")[0] + "/"):
            return cls  # type: ignore[no-any-return]
    return None


def model_class(fmt: str) -> type:
    """The class whose ``load`` reads files of format ``fmt``: a registered reader of its family, else ``MLPDynamics``.

    The registered readers' modules are imported only for a format that is not ``MLPDynamics``'s
    (an MLP model file loads without the racing case). ``MLPDynamics.load`` refuses any format
    that is not its own, naming it.
    """
    from residual_mppi_gym.dynamics.mlp import FORMAT as MLP_FORMAT
    from residual_mppi_gym.dynamics.mlp import MLPDynamics

    fmt = str(fmt)
    if not fmt.startswith(MLP_FORMAT.partition("/")[0] + "/"):
        found = _registered_reader(fmt)
        if found is None:
            for module in PROVIDERS[MODEL_FILE]:  # the listed modules register their readers when imported
                importlib.import_module(module)
            found = _registered_reader(fmt)
        if found is not None:
            return found
    return MLPDynamics


def load_model_file(path: str | os.PathLike[str], env: Any | None = None, map_location: str | torch.device = "cpu") -> Any:
    """Load a saved planning model of any of the package's formats; with ``env``, checked against its spaces.

    :func:`~residual_mppi_gym.assets.load_dynamics` (shipped models), the harness's fine-tuned model
    (:func:`residual_mppi_gym.eval.jobs.model_from_bytes`) and a policy file's model all load through it.

    Raises:
        CorruptFileError: unreadable, altered after it was written, or of an unknown format.
        SpaceMismatchError: made for other spaces than ``env``'s.
    """
    fmt = load_payload(path, "dynamics model").get("format", "")
    return model_class(fmt).load(path, env=env, map_location=map_location)  # type: ignore[attr-defined]
