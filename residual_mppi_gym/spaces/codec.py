"""``ObservationCodec``: a ``Dict`` of Boxes seen as ordered key slices of one flat vector.

The planner works on flat ``(N, n)`` tensors and knows nothing of Gymnasium. Goal-conditioned
envs (``observation``, ``achieved_goal``, ``desired_goal``) and SB3 ``MultiInputPolicy``
models speak in dicts. The codec translates between the two:

* the flat layout is the one of ``gymnasium.spaces.flatten`` (keys in the space's order,
  each part flattened C-style), so it equals what ``FlattenObservation`` would produce;
* batched torch views ``(N, n) <-> {key: (N, *shape_k)}`` for priors and rewards;
* *static* keys (by default ``desired_goal``) are carried through a dynamics model
  unchanged; the other, *dynamic*, keys are the part a model predicts;
* :meth:`to_dict` / :meth:`from_dict` store it in model and dataset files.

Only Dicts whose every part is a ``Box`` are accepted; anything else is refused with the
key and the reason.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.errors import SpaceMismatchError, UnsupportedSpaceError
from residual_mppi_gym.types import DictRewardFn, RewardFn
from residual_mppi_gym.utils.spaces import check_space_dict, space_from_dict, space_to_dict

Tensor = torch.Tensor
DEFAULT_STATIC_KEYS: tuple[str, ...] = ("desired_goal",)

_WHY = {
    gym.spaces.Dict: "nested Dict observations are not supported; flatten that part first "
    "(e.g. a TransformObservation that merges it into its parent) or drop it with FilterObservation",
    gym.spaces.Tuple: "Tuple parts are not supported; turn it into Box entries of the Dict",
    gym.spaces.Discrete: "discrete parts cannot be predicted by a regression dynamics model; one-hot encode it "
    "into a Box or drop it with FilterObservation",
    gym.spaces.MultiDiscrete: "discrete parts cannot be predicted by a regression dynamics model; one-hot encode it "
    "into a Box or drop it with FilterObservation",
    gym.spaces.MultiBinary: "binary parts cannot be predicted by a regression dynamics model; cast it to a Box "
    "or drop it with FilterObservation",
}


def _check_parts(space: gym.spaces.Dict, what: str) -> None:
    for key, part in space.spaces.items():
        if isinstance(part, gym.spaces.Box):
            continue
        why = next((text for cls, text in _WHY.items() if isinstance(part, cls)), "only Box parts are supported")
        raise UnsupportedSpaceError(f"{what}: key {key!r} is a {type(part).__name__} ({part}): {why}")


class ObservationCodec:
    """A Dict-of-Box observation space as key slices of one flat vector.

    Example:
        >>> import gymnasium as gym, numpy as np, torch
        >>> space = gym.spaces.Dict(
        ...     achieved_goal=gym.spaces.Box(-1.0, 1.0, (2,)),
        ...     desired_goal=gym.spaces.Box(-1.0, 1.0, (2,)),
        ...     observation=gym.spaces.Box(-5.0, 5.0, (3,)),
        ... )
        >>> codec = ObservationCodec(space)
        >>> codec.size, codec.static_keys, codec.dynamic_keys
        (7, ('desired_goal',), ('achieved_goal', 'observation'))
        >>> flat = codec.flatten({"observation": np.arange(3), "achieved_goal": [0, 1], "desired_goal": [2, 3]})
        >>> flat.tolist()
        [0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 2.0]
        >>> codec.unflatten_batch(torch.as_tensor(flat).expand(5, 7))["desired_goal"].shape
        torch.Size([5, 2])

    Args:
        space: A ``gymnasium.spaces.Dict`` whose every part is a ``Box``.
        static_keys: Keys a dynamics model carries through unchanged. ``None``: those of
            ``("desired_goal",)`` the space has.
        what: What the space belongs to, for error messages.

    Attributes:
        space: The Dict.
        keys: Its keys, in flat order.
        slices: ``{key: slice}`` of each key in the flat vector.
        shapes: ``{key: shape}`` of each part.
        flat_space: The flat ``Box`` (as ``gymnasium.spaces.flatten_space``).
        size: ``n``, the flat size.
        static_keys: Keys carried through unchanged; ``dynamic_keys`` the others.
        dynamic_index: ``(n_dyn,)`` int64 flat indices of the dynamic keys.
        static_index: ``(n - n_dyn,)`` int64 flat indices of the static keys.

    Raises:
        UnsupportedSpaceError: ``space`` is not a Dict, or a part is not a Box (the message
            names the key and why).
        ValueError: a static key is not in the space, or every key is static.
    """

    def __init__(self, space: gym.spaces.Dict, static_keys: Sequence[str] | None = None, what: str = "observation space") -> None:
        if not isinstance(space, gym.spaces.Dict):
            raise UnsupportedSpaceError(f"ObservationCodec describes a Dict of Boxes, got {type(space).__name__} ({space})")
        if len(space.spaces) == 0:
            raise UnsupportedSpaceError(f"{what}: the Dict has no keys")
        _check_parts(space, what)
        self.space = space
        self.keys: tuple[str, ...] = tuple(space.spaces)
        self.shapes: dict[str, tuple[int, ...]] = {k: tuple(cast(gym.spaces.Box, space[k]).shape) for k in self.keys}
        self.slices: dict[str, slice] = {}
        start = 0
        for key in self.keys:
            stop = start + int(np.prod(self.shapes[key], dtype=np.int64))
            self.slices[key] = slice(start, stop)
            start = stop
        self.size = start
        self.flat_space = cast(gym.spaces.Box, gym.spaces.flatten_space(space))  # a Dict of Boxes flattens to a Box
        if static_keys is None:
            static = tuple(k for k in DEFAULT_STATIC_KEYS if k in self.keys)
        else:
            if isinstance(static_keys, str):
                raise TypeError(f"static_keys must be a sequence of keys, got the string {static_keys!r}")
            unknown = [k for k in static_keys if k not in self.keys]
            if unknown:
                raise ValueError(f"static key(s) {unknown} are not in the {what}; its keys are {list(self.keys)}")
            static = tuple(k for k in self.keys if k in set(static_keys))
        if len(static) == len(self.keys):
            raise ValueError(f"every key of the {what} is static ({list(static)}): a dynamics model would predict nothing")
        self.static_keys = static
        self.dynamic_keys = tuple(k for k in self.keys if k not in static)

        def index(keys: tuple[str, ...]) -> np.ndarray:
            parts = [np.arange(self.slices[k].start, self.slices[k].stop) for k in keys]
            return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

        self.dynamic_index = index(self.dynamic_keys)
        self.static_index = index(self.static_keys)

    def __repr__(self) -> str:
        parts = ", ".join(f"{k}: {self.shapes[k]}" for k in self.keys)
        return f"ObservationCodec({{{parts}}}, static_keys={list(self.static_keys)})"

    # -- numpy, one observation ----------------------------------------------------------
    def flatten(self, obs: Mapping[str, Any] | object) -> np.ndarray:
        """``{key: shape_k}`` -> ``(n,)`` in ``flat_space.dtype`` (equal to ``gymnasium.spaces.flatten``).

        Raises:
            SpaceMismatchError: ``obs`` is not a dict, a key is missing or a part has the wrong size.
        """
        if not isinstance(obs, Mapping):
            raise SpaceMismatchError(f"expected a dict observation with keys {list(self.keys)}, got {type(obs).__name__}")
        parts = []
        for key in self.keys:
            if key not in obs:
                raise SpaceMismatchError(f"the observation has no key {key!r}; expected keys {list(self.keys)}")
            part = np.asarray(obs[key], dtype=self.flat_space.dtype).reshape(-1)
            size = self.slices[key].stop - self.slices[key].start
            if part.size != size:
                raise SpaceMismatchError(
                    f"observation[{key!r}] has {part.size} values, expected {size} (shape {self.shapes[key]})"
                )
            parts.append(part)
        return np.concatenate(parts)

    def unflatten(self, flat: Any) -> dict[str, np.ndarray]:
        """``(n,)`` -> ``{key: shape_k}`` arrays in each part's dtype (copies)."""
        flat = np.asarray(flat)
        if flat.shape != (self.size,):
            raise SpaceMismatchError(f"expected a flat observation of shape ({self.size},), got {flat.shape}")
        return {k: flat[self.slices[k]].reshape(self.shapes[k]).astype(self.space[k].dtype) for k in self.keys}

    # -- torch, batched ------------------------------------------------------------------
    def flatten_batch(self, obs: Mapping[str, Tensor]) -> Tensor:
        """``{key: (N, *shape_k)}`` -> ``(N, n)`` (any leading batch dims, shared by all keys)."""
        if not isinstance(obs, Mapping):
            raise SpaceMismatchError(f"expected a dict of tensors with keys {list(self.keys)}, got {type(obs).__name__}")
        missing = [k for k in self.keys if k not in obs]
        if missing:
            raise SpaceMismatchError(f"the observation batch has no key(s) {missing}; expected keys {list(self.keys)}")
        first = obs[self.keys[0]]
        lead = first.shape[: first.dim() - len(self.shapes[self.keys[0]])]
        parts = []
        for key in self.keys:
            part = obs[key]
            if tuple(part.shape) != (*lead, *self.shapes[key]):
                raise SpaceMismatchError(f"obs[{key!r}] has shape {tuple(part.shape)}, expected {(*lead, *self.shapes[key])}")
            parts.append(part.reshape(*lead, -1))
        return torch.cat(parts, dim=-1)

    def unflatten_batch(self, flat: Tensor) -> dict[str, Tensor]:
        """``(N, n)`` -> ``{key: (N, *shape_k)}`` views of ``flat`` (any leading batch dims)."""
        if flat.shape[-1] != self.size:
            raise SpaceMismatchError(f"expected flat observations of shape (N, {self.size}), got {tuple(flat.shape)}")
        lead = flat.shape[:-1]
        return {k: flat[..., self.slices[k]].reshape(*lead, *self.shapes[k]) for k in self.keys}

    # -- checks and files ----------------------------------------------------------------
    def check_space(self, space: gym.Space[Any], what: str, source: str) -> None:
        """Raise ``SpaceMismatchError`` unless ``space`` is a Dict with the same keys, order and Boxes."""
        if not isinstance(space, gym.spaces.Dict):
            raise SpaceMismatchError(
                f"{source} was made for Dict {what} (keys {list(self.keys)}), got a {type(space).__name__} space"
            )
        check_space_dict(space, space_to_dict(self.space), what, source)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description: ``{"space": <Dict>, "static_keys": [...]}``."""
        return {"space": space_to_dict(self.space), "static_keys": list(self.static_keys)}

    @classmethod
    def from_dict(cls, stored: dict[str, Any]) -> ObservationCodec:
        """The codec :meth:`to_dict` described (its Boxes are float32)."""
        space = cast(gym.spaces.Dict, space_from_dict(stored["space"]))  # __init__ refuses anything else
        return cls(space, static_keys=stored["static_keys"])


class DictObservationReward:
    """A reward on dicts of tensors seen as one on flat tensors (what the planner calls).

    Args:
        reward: ``r(obs, action, next_obs) -> (N,)`` with ``obs`` and ``next_obs``
            ``{key: (N, *shape_k)}`` dicts of tensors.
        codec: How the flat observations split into keys.
    """

    def __init__(self, reward: DictRewardFn, codec: ObservationCodec) -> None:
        if not callable(reward):
            raise TypeError(f"the reward must be callable (obs, action, next_obs) -> (N,), got {type(reward).__name__}")
        self.reward, self.codec = reward, codec

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:
        """``(N, n), (N, m), (N, n) -> (N,)``."""
        return self.reward(self.codec.unflatten_batch(obs), action, self.codec.unflatten_batch(next_obs))

    def __repr__(self) -> str:
        return f"DictObservationReward({self.reward!r})"


def flat_reward(reward: RewardFn | DictRewardFn, codec: ObservationCodec | None) -> RewardFn:
    """The reward the planner calls on flat rows: ``reward`` itself, or with ``codec`` its :class:`DictObservationReward`.

    Args:
        reward: ``r(obs, action, next_obs) -> (N,)`` on flat ``(N, n)`` rows (no codec), or on
            ``{key: (N, *shape_k)}`` dicts of tensors (a Dict space's codec).
        codec: The Dict space's codec, ``None`` for a Box space.
    """
    if codec is None:
        return cast(RewardFn, reward)
    return DictObservationReward(cast(DictRewardFn, reward), codec)


def observation_codec(
    space: gym.Space[Any] | ObservationCodec, what: str, static_keys: Sequence[str] | None = None
) -> tuple[gym.spaces.Box, ObservationCodec | None]:
    """The flat Box an object reads, and the codec when the space is a Dict.

    Args:
        space: A ``Box`` (no codec), a ``Dict`` of Boxes, or an :class:`ObservationCodec`.
        what: What the space belongs to, for messages (e.g. ``"model observation space"``).
        static_keys: For a Dict: the static keys (default ``desired_goal``); must be
            ``None`` for a Box or a codec (which already has its own).

    Raises:
        UnsupportedSpaceError: any other space (the message names the key and why).
    """
    if isinstance(space, ObservationCodec):
        if static_keys is not None and tuple(static_keys) != space.static_keys:
            raise ValueError(f"static_keys {list(static_keys)} contradict the codec's {list(space.static_keys)}")
        return space.flat_space, space
    if isinstance(space, gym.spaces.Dict):
        codec = ObservationCodec(space, static_keys, what=what)
        return codec.flat_space, codec
    if static_keys is not None:
        raise ValueError(f"static_keys only apply to Dict observation spaces; the {what} is a {type(space).__name__}")
    if not isinstance(space, gym.spaces.Box):
        raise UnsupportedSpaceError(
            f"the {what} must be a gymnasium.spaces.Box or a Dict of Boxes, got {type(space).__name__} ({space})"
        )
    return space, None


def check_stored_observations(
    expected: gym.Space[Any] | ObservationCodec,
    stored_space: dict[str, Any],
    stored_codec: dict[str, Any] | None,
    source: str,
) -> None:
    """Check a file's observation description against what the caller expects.

    Args:
        expected: The Box, Dict or codec the caller will use the file with.
        stored_space: The file's flat observation Box (:func:`space_to_dict`).
        stored_codec: The file's :meth:`ObservationCodec.to_dict`, ``None`` for Box files.
        source: The file, for messages.

    Raises:
        SpaceMismatchError: Box against Dict, other keys, shapes or bounds.
    """
    space = expected.space if isinstance(expected, ObservationCodec) else expected
    if stored_codec is None:
        if isinstance(space, gym.spaces.Dict):
            raise SpaceMismatchError(
                f"{source} was made for Box observations of shape {tuple(stored_space['shape'])}, got a Dict space "
                f"with keys {list(space.spaces)}"
            )
        check_space_dict(cast(gym.spaces.Box, space), stored_space, "observations", source)  # callers give a Box or a Dict
        return
    if not isinstance(space, gym.spaces.Dict):
        keys = list(stored_codec["space"]["spaces"])
        raise SpaceMismatchError(
            f"{source} was made for Dict observations with keys {keys}, got a {type(space).__name__} space; "
            "give the env's Dict observation space (or the env)"
        )
    check_space_dict(space, stored_codec["space"], "observations", source)
    if isinstance(expected, ObservationCodec) and list(expected.static_keys) != list(stored_codec["static_keys"]):
        raise SpaceMismatchError(
            f"{source} carries static keys {stored_codec['static_keys']} through, the codec given {list(expected.static_keys)}"
        )
