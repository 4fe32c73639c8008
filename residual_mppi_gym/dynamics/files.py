"""Which class reads a saved planning model: the file's format tag decides, here and nowhere else.

:func:`~residual_mppi_gym.assets.load_dynamics` (shipped models) and the harness's fine-tuned
model (:func:`residual_mppi_gym.eval.jobs.model_from_bytes`) both load through
:func:`load_model_file`. A new model type saved under a format tag of its own
(:func:`~residual_mppi_gym.utils.torch_files.save_model`) is added to :func:`model_class`.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from residual_mppi_gym.utils.torch_files import load_payload

#: The format tags of :class:`~residual_mppi_gym.racing.split.SplitStateDynamics` files start with this.
SPLIT_STATE_FORMAT = "residual_mppi_gym.SplitStateDynamics/"


def model_class(fmt: str) -> type:
    """The class whose ``load`` reads files of format ``fmt``: ``SplitStateDynamics``, else ``MLPDynamics``.

    ``MLPDynamics.load`` refuses any format that is not its own, naming it.
    """
    if str(fmt).startswith(SPLIT_STATE_FORMAT):
        from residual_mppi_gym.racing.split import SplitStateDynamics

        return SplitStateDynamics
    from residual_mppi_gym.dynamics.mlp import MLPDynamics

    return MLPDynamics


def load_model_file(path: str | os.PathLike[str], env: Any | None = None, map_location: str | torch.device = "cpu") -> Any:
    """Load a saved planning model of any of the package's formats; with ``env``, checked against its spaces.

    Raises:
        CorruptFileError: unreadable, altered after it was written, or of an unknown format.
        SpaceMismatchError: made for other spaces than ``env``'s.
    """
    fmt = load_payload(path, "dynamics model").get("format", "")
    return model_class(fmt).load(path, env=env, map_location=map_location)  # type: ignore[attr-defined]
