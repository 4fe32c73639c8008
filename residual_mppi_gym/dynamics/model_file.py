"""What every planning model's file loader shares: the spaces it is checked against, the weights it restores.

:class:`ModelFile` is the base of :class:`~residual_mppi_gym.dynamics.MLPDynamics`,
:class:`~residual_mppi_gym.dynamics.EnsembleDynamics` and
:class:`~residual_mppi_gym.racing.split.SplitStateDynamics`. Its :meth:`~ModelFile.load` reads the
sealed file (:func:`~residual_mppi_gym.utils.torch_files.load_payload`: checksum, format, entries), lets
the class check the file and build itself (:meth:`~ModelFile.from_file`), then restores the
weights and the metadata saved with them (``extra``). Each class writes its file with
:func:`~residual_mppi_gym.utils.torch_files.save_model`.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar, NamedTuple, TypeVar

import gymnasium as gym
import torch
from torch import nn

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.priors.base import require_box
from residual_mppi_gym.spaces.codec import ObservationCodec
from residual_mppi_gym.utils.spaces import check_space_dict
from residual_mppi_gym.utils.torch_files import load_payload

_Model = TypeVar("_Model", bound="ModelFile")

#: The entries every model file holds (``save_model`` writes them).
MODEL_ENTRIES = ("kwargs", "observation_space", "action_space", "state_dict")


class LoadedFile(NamedTuple):
    """A model file :meth:`ModelFile.load` read, and what it was asked to fit.

    Attributes:
        payload: The file's entries (checksum, format and :attr:`ModelFile.FILE_ENTRIES` checked).
        path: The file, for messages.
        observation_space: The expected observation space, or ``None`` to take the file's.
        action_space: The expected action Box, or ``None``.
        env: The env given to :meth:`ModelFile.load`, or ``None``.
    """

    payload: dict[str, Any]
    path: str | os.PathLike[str]
    observation_space: gym.Space[Any] | ObservationCodec | None
    action_space: gym.Space[Any] | None
    env: gym.Env | None

    def check_box_spaces(self, *, observations: bool = True) -> None:
        """Raise unless the file was made for the expected Box spaces (each one given; ``None``: not checked).

        Args:
            observations: Check the observation space too (``False``: the loader checked it itself).

        Raises:
            UnsupportedSpaceError: a given space is not a Box.
            SpaceMismatchError: the file's space differs (shape or bounds).
        """
        payload, source = self.payload, f"model {self.path}"
        if observations and self.observation_space is not None:
            expected = require_box(self.observation_space, "observation space")
            check_space_dict(expected, payload["observation_space"], "observations", source)
        if self.action_space is not None:
            check_space_dict(require_box(self.action_space, "action space"), payload["action_space"], "actions", source)


class ModelFile(nn.Module):
    """A ``torch.nn.Module`` planning model that loads from its own sealed file.

    Attributes:
        FILE_FORMATS: The ``"format"`` tags its files may carry.
        FILE_ENTRIES: The entries its files must hold (named when one lacks them).
        extra: The JSON-able metadata saved with the model (how it was trained); set by :meth:`load`.
    """

    FILE_FORMATS: ClassVar[tuple[str, ...]]
    FILE_ENTRIES: ClassVar[tuple[str, ...]] = MODEL_ENTRIES
    extra: dict[str, Any]

    @classmethod
    def load(
        cls: type[_Model],
        path: str | os.PathLike[str],
        observation_space: gym.Space[Any] | ObservationCodec | None = None,
        action_space: gym.Space[Any] | None = None,
        env: gym.Env | None = None,
        map_location: str | torch.device = "cpu",
    ) -> _Model:
        """Load a model its ``save`` wrote, checking it was made for these spaces (what else: :meth:`from_file`).

        Args:
            path: The file.
            observation_space: Expected observation space (or give ``env``).
            action_space: Expected action Box (or give ``env``).
            env: An env whose spaces (and, for a racing model, track) the model must fit.
            map_location: Device to load onto.

        Raises:
            CorruptFileError: unreadable, truncated, altered after it was written (its checksum
                does not match), lacking entries (named), not a file of this class, kwargs that
                do not build one, or weights that do not fit the stored architecture.
            SpaceMismatchError: made for other spaces (or, for a racing model, another layout or track).
        """
        if env is not None:
            observation_space, action_space = env.observation_space, env.action_space
        payload = load_payload(path, cls.__name__, cls.FILE_FORMATS, map_location, cls.FILE_ENTRIES)
        model = cls.from_file(LoadedFile(payload, path, observation_space, action_space, env))
        try:
            model.load_state_dict(payload["state_dict"])
        except RuntimeError as exc:
            raise CorruptFileError(f"{path}: weights do not fit the stored architecture ({exc})") from exc
        model.extra = payload.get("extra", {})
        return model.to(map_location).eval()

    @classmethod
    def from_file(cls: type[_Model], file: LoadedFile) -> _Model:
        """Check a read file against what :meth:`load` was asked (spaces, ``env``); the untrained model it describes.

        Raises:
            CorruptFileError: entries that do not build one.
            SpaceMismatchError: made for other spaces.
        """
        raise NotImplementedError(f"{cls.__name__} does not say how to build itself from its file")
