"""Which class reads a saved planning model: the file's format tag decides, here and nowhere else.

:func:`~residual_mppi_gym.assets.load_dynamics` (shipped models) and the harness's fine-tuned
model (:func:`residual_mppi_gym.eval.jobs.model_from_bytes`) both load through
:func:`load_model_file`. The table of formats is open: a model type saved under a format tag of
its own (:func:`~residual_mppi_gym.utils.torch_files.save_model`) carries that tag as its class's
``FORMAT`` and registers the class for
:data:`~residual_mppi_gym.utils.registry.MODEL_FILE` where it is defined
(``@registered(MODEL_FILE)``, its module listed in :data:`~residual_mppi_gym.utils.registry.PROVIDERS`),
as the racing case's :class:`~residual_mppi_gym.racing.split.SplitStateDynamics` does. A file is
data anyone may have edited, so its tag only chooses among the registered classes: reading one
imports no module but those ``PROVIDERS`` lists, and nothing here imports a case study.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

import torch

from residual_mppi_gym.utils.registry import MODEL_FILE, PROVIDERS, REGISTRY
from residual_mppi_gym.utils.torch_files import load_payload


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

    Raises:
        CorruptFileError: unreadable, altered after it was written, or of an unknown format.
        SpaceMismatchError: made for other spaces than ``env``'s.
    """
    fmt = load_payload(path, "dynamics model").get("format", "")
    return model_class(fmt).load(path, env=env, map_location=map_location)  # type: ignore[attr-defined]
