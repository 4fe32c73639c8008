"""``MLPDynamics``: a normalised MLP predicting ``Δobs`` (the paper's 4×256 Mish model by default).

File format: ``torch.save`` of a dict (weights only). Box models are written as
``MLPDynamics/1`` exactly as before; Dict models as ``MLPDynamics/2``, which adds
``observation_codec`` (the Dict and its static keys) while ``observation_space`` stays the
flat Box the model reads. Both versions load.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.model_file import LoadedFile, ModelFile
from residual_mppi_gym.errors import CorruptFileError, SpaceMismatchError
from residual_mppi_gym.nn import Mish, mlp_forward
from residual_mppi_gym.priors.base import require_box
from residual_mppi_gym.spaces.codec import ObservationCodec, check_stored_observations, observation_codec
from residual_mppi_gym.utils.spaces import space_from_dict
from residual_mppi_gym.utils.torch_files import save_model

FORMAT = "residual_mppi_gym.MLPDynamics/1"
FORMAT_DICT = "residual_mppi_gym.MLPDynamics/2"
#: ``"mish"`` is :class:`residual_mppi_gym.nn.Mish`: ``nn.Mish``'s values (to float32 rounding) at a third of its CPU cost.
_ACTIVATIONS = {"mish": Mish, "relu": nn.ReLU, "silu": nn.SiLU, "tanh": nn.Tanh, "elu": nn.ELU}


def mlp_stack(n_in: int, hidden: Sequence[int], n_out: int, activation: str) -> nn.Sequential:
    """``n_in -> hidden... -> n_out``: ``Linear`` layers with ``activation`` after each hidden one, none after the last.

    The network of :class:`MLPDynamics` and of the racing case's ``SplitStateDynamics`` (its
    ``state_dict`` keys ``0.weight``, ``0.bias``, ``2.weight``, ...).
    """
    layers: list[nn.Module] = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, h), _ACTIVATIONS[activation]()]
        width = h
    layers.append(nn.Linear(width, n_out))
    return nn.Sequential(*layers)


class MLPDynamics(ModelFile):
    """``x_{t+1} = x_t + σ_Δ·net((x_t − μ_x)/σ_x, (u_t − μ_u)/σ_u) + μ_Δ``.

    Inputs and the predicted change ``Δ = x_{t+1} − x_t`` are normalised with statistics
    fitted on data (:meth:`fit_normalization`) and stored with the weights, so a saved model
    predicts exactly as the one that was saved.

    **Dict observations** (goal-conditioned envs): the model reads and returns flat ``(N, n)``
    rows in the layout of its :attr:`observation_codec`. Only the *dynamic* keys (e.g.
    ``observation``, ``achieved_goal``) are the network's input and output, ``x`` above
    being their ``n_dyn`` values; the *static* keys (default ``desired_goal``) are copied
    from input to output bit for bit and are not an input of the network (a goal does
    not drive the physics).

    Example:
        >>> import gymnasium as gym, torch
        >>> obs_space, act_space = gym.spaces.Box(-1.0, 1.0, (3,)), gym.spaces.Box(-2.0, 2.0, (1,))
        >>> model = MLPDynamics(obs_space, act_space, hidden=(32, 32))
        >>> model(torch.zeros(5, 3), torch.zeros(5, 1)).shape
        torch.Size([5, 3])

    Args:
        observation_space: Box the model predicts in, or a Dict of Boxes (or an
            :class:`~residual_mppi_gym.spaces.ObservationCodec`).
        action_space: Box of the actions.
        hidden: Hidden layer widths (paper: 4×256).
        activation: ``"mish"`` (paper), ``"relu"``, ``"silu"``, ``"tanh"`` or ``"elu"``.
        static_keys: For a Dict space: the keys carried through unchanged (default: those
            of ``("desired_goal",)`` present).

    Attributes:
        observation_space: The Box of the rows the model reads (for a Dict, the flat Box).
        observation_codec: The codec of a Dict space, ``None`` for a Box.
    """

    # Buffers (register_buffer in __init__), typed for the checker.
    dynamic_index: torch.Tensor
    obs_mean: torch.Tensor
    obs_std: torch.Tensor
    act_mean: torch.Tensor
    act_std: torch.Tensor
    delta_mean: torch.Tensor
    delta_std: torch.Tensor

    #: The format tags of its files: Box observations, and Dict ones (with an ``observation_codec``).
    FILE_FORMATS = (FORMAT, FORMAT_DICT)

    def __init__(
        self,
        observation_space: gym.Space[Any] | ObservationCodec,
        action_space: gym.Space[Any],
        hidden: Sequence[int] = (256, 256, 256, 256),
        activation: str = "mish",
        static_keys: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        if isinstance(observation_space, gym.spaces.Box) and static_keys is None:
            self.observation_space, self.observation_codec = observation_space, None
        else:
            self.observation_space, self.observation_codec = observation_codec(
                observation_space, "model observation space", static_keys
            )
        self.action_space = require_box(action_space, "model action space")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(_ACTIVATIONS)}, got {activation!r}")
        if not hidden or any(int(h) < 1 for h in hidden):
            raise ValueError(f"hidden must be a non-empty sequence of positive widths, got {hidden!r}")
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        n, m = self.observation_space.shape[0], self.action_space.shape[0]
        self.n, self.m = n, m
        codec = self.observation_codec
        n_dyn = n if codec is None else len(codec.dynamic_index)
        if codec is not None:  # not in the state_dict: the codec in the file says where the keys lie
            self.register_buffer("dynamic_index", torch.as_tensor(codec.dynamic_index), persistent=False)
        self.net = mlp_stack(n_dyn + m, self.hidden, n_dyn, activation)
        for name, size in (("obs", n_dyn), ("act", m), ("delta", n_dyn)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))
        self.eval()

    # -- prediction -----------------------------------------------------------------------
    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(N, n), (N, m) -> (N, n)`` next observations (in the input's dtype).

        With a Dict codec, the static keys' columns of the output are those of ``obs``.
        """
        if self.observation_codec is not None:
            index = self.dynamic_index
            dynamic = self._predict(obs.index_select(-1, index), action)
            return obs.index_copy(-1, index, dynamic)
        return self._predict(obs, action)

    def _predict(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(N, n_dyn), (N, m) -> (N, n_dyn)``: the network on the predicted columns."""
        dtype = obs.dtype
        param = self.obs_mean
        x = obs.to(param.dtype)
        u = action.to(param.dtype)
        z = torch.cat([(x - self.obs_mean) / self.obs_std, (u - self.act_mean) / self.act_std], dim=-1)
        delta = mlp_forward(self.net, z) * self.delta_std + self.delta_mean  # blocked; bf16 under precision("bf16")
        return (x + delta).to(dtype)

    @torch.no_grad()
    def fit_normalization(self, dataset: TransitionDataset, min_std: float = 1e-6) -> None:
        """Set input and output statistics from ``dataset`` (std floored at ``min_std``)."""
        arrays = dataset.arrays()
        if len(dataset) == 0:
            raise ValueError("cannot fit normalisation on an empty dataset")
        if arrays["obs"].shape[1] != self.n:
            raise SpaceMismatchError(f"the dataset holds observations of size {arrays['obs'].shape[1]}, the model reads {self.n}")
        obs, next_obs = arrays["obs"], arrays["next_obs"]
        if self.observation_codec is not None:
            index = self.observation_codec.dynamic_index
            obs, next_obs = obs[:, index], next_obs[:, index]
        stats = {
            "obs": obs,
            "act": arrays["action"],
            "delta": next_obs - obs,
        }
        for name, values in stats.items():
            values = values.astype(np.float64)
            getattr(self, f"{name}_mean").copy_(torch.as_tensor(values.mean(0)))
            getattr(self, f"{name}_std").copy_(torch.as_tensor(np.maximum(values.std(0), min_std)))

    def scaled_error(self, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``(..., n), (..., n) -> (..., n_dyn)``: ``(x − x̂)/σ_x`` on the predicted columns.

        The static keys of a Dict model are copied, not predicted, so they are left out.
        """
        diff = pred - target
        if self.observation_codec is not None:
            diff = diff.index_select(-1, self.dynamic_index)
        return diff / self.obs_std

    # -- files ----------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str], **extra: Any) -> None:
        """Save constructor parameters, weights, normalisation, spaces and package version, atomically.

        Args:
            path: Destination (``.pt``).
            **extra: JSON-able metadata to keep with the model (e.g. how it was trained).
        """
        kwargs = {"hidden": list(self.hidden), "activation": self.activation}
        if self.observation_codec is None:
            save_model(path, self, FORMAT, kwargs, extra)
        else:
            save_model(path, self, FORMAT_DICT, kwargs, extra, observation_codec=self.observation_codec.to_dict())

    @classmethod
    def from_file(cls, file: LoadedFile) -> MLPDynamics:
        """:meth:`~residual_mppi_gym.dynamics.model_file.ModelFile.load`'s checks of an ``MLPDynamics`` file.

        ``observation_space`` may be a Box, a Dict of Boxes or an
        :class:`~residual_mppi_gym.spaces.ObservationCodec`.

        Raises:
            CorruptFileError: a Dict file (format 2) without its ``observation_codec`` entry (or a Box file
                with one), or kwargs that do not build an ``MLPDynamics``.
            SpaceMismatchError: made for other spaces.
        """
        payload, path, observation_space = file.payload, file.path, file.observation_space
        obs_d, act_d = payload["observation_space"], payload["action_space"]
        codec_d = payload.get("observation_codec")
        if codec_d is None and payload["format"] == FORMAT_DICT:
            raise CorruptFileError(f"{path}: the {FORMAT_DICT} file lacks the entries ['observation_codec']")
        if (codec_d is None) != (payload["format"] == FORMAT):
            raise CorruptFileError(f"{path}: format {payload['format']!r} does not fit its observation_codec entry")
        stored = isinstance(observation_space, (gym.spaces.Dict, ObservationCodec)) or codec_d is not None
        if observation_space is not None and stored:  # a Dict space: its keys and layout
            check_stored_observations(observation_space, obs_d, codec_d, f"model {path}")
        file.check_box_spaces(observations=not stored)
        obs_space = space_from_dict(obs_d) if codec_d is None else ObservationCodec.from_dict(codec_d)
        if not isinstance(payload["kwargs"], dict):
            raise CorruptFileError(f"{path}: kwargs should be a dict, got {type(payload['kwargs']).__name__}")
        try:
            return cls(obs_space, space_from_dict(act_d), **payload["kwargs"])
        except TypeError as exc:
            raise CorruptFileError(f"{path}: its kwargs {payload['kwargs']} do not build an MLPDynamics ({exc})") from exc
