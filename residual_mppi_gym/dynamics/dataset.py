"""``TransitionDataset``: a ring buffer of transitions with episode-safe windows and atomic files.

Every transition keeps its episode id and its step within the episode, so windows of ``H``
consecutive steps never cross an episode boundary (a reset, a termination or a
truncation), even after the ring buffer wraps.

Dict observations (goal-conditioned envs) are stored as flat rows in the layout of an
:class:`~residual_mppi_gym.spaces.ObservationCodec`, and the codec is saved with them.

File format: an ``.npz`` with a JSON ``meta`` entry and one array per field. Box datasets are
written as ``TransitionDataset/1`` exactly as before; Dict datasets as ``TransitionDataset/2``,
whose ``meta`` adds ``observation_codec`` (the Dict and its static keys) while
``observation_space`` stays the flat Box of the rows. Both versions load. ``meta["sha256"]``
is the :func:`~residual_mppi_gym.utils.integrity.content_digest` of the rest of ``meta`` and
the arrays, checked on load (a file without it loads only inside ``allow_unverified()``).

**Only finite data.** A transition whose ``obs``, ``action``, ``next_obs`` or ``reward`` holds
NaN, inf or a value beyond float32's range is refused by :meth:`~TransitionDataset.add`,
:meth:`~TransitionDataset.extend`, :meth:`~TransitionDataset.load` and
:meth:`~TransitionDataset.from_minari` with a :class:`~residual_mppi_gym.errors.NonFiniteDataError`
naming the row and the field (for Dict observations, the key). With ``nonfinite="skip"`` it is
left out instead and counted in :attr:`~TransitionDataset.skipped_nonfinite`; the transitions
around it then do not chain (no window spans the gap).
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym._version import __version__
from residual_mppi_gym.errors import CorruptFileError, NonFiniteDataError, NonFiniteFileError, SpaceMismatchError
from residual_mppi_gym.priors.base import require_box
from residual_mppi_gym.spaces.codec import ObservationCodec, check_stored_observations, observation_codec
from residual_mppi_gym.utils.finite import FLOAT32_MAX, NonFinitePolicy, check_nonfinite_policy, nonfinite_rows
from residual_mppi_gym.utils.integrity import CHECKSUM_KEY, content_digest, verify
from residual_mppi_gym.utils.io import atomic_write_bytes
from residual_mppi_gym.utils.spaces import check_space_dict, space_from_dict, space_to_dict

FORMAT = "residual_mppi_gym.TransitionDataset/1"
FORMAT_DICT = "residual_mppi_gym.TransitionDataset/2"
_FIELDS = ("obs", "action", "next_obs", "reward", "terminated", "truncated", "episode", "step")
#: The fields that must be finite (the others are flags and counters).
FLOAT_FIELDS = ("obs", "action", "next_obs", "reward")
_FLOAT32_MAX_SQUARED = FLOAT32_MAX**2  # Σx² below it: every |x| is (one BLAS call, the fast check of add)


@dataclass(frozen=True)
class WindowBatch:
    """``B`` windows of ``H`` consecutive transitions.

    Attributes:
        obs: ``(B, n)`` the first observation ``s_0`` of each window.
        actions: ``(B, H, m)`` actions ``a_0 … a_{H-1}``.
        next_obs: ``(B, H, n)`` observations ``s_1 … s_H``.
    """

    obs: torch.Tensor
    actions: torch.Tensor
    next_obs: torch.Tensor


class TransitionDataset:
    """Transitions ``(obs, action, next_obs, reward, terminated, truncated, episode, step)``.

    Example:
        >>> import gymnasium as gym, numpy as np
        >>> space = gym.spaces.Box(-1.0, 1.0, (2,))
        >>> data = TransitionDataset(space, space, capacity=100)
        >>> for t in range(5):
        ...     data.add(np.full(2, t), np.zeros(2), np.full(2, t + 1), 0.0, terminated=t == 2, truncated=False)
        >>> len(data), data.num_windows(2)   # episode 0: steps 0-2, episode 1: steps 0-1
        (5, 3)

    Args:
        observation_space: Box of the observations, or a Dict of Boxes (or an
            :class:`~residual_mppi_gym.spaces.ObservationCodec`): :meth:`add` then takes dict
            observations and stores them flattened.
        action_space: Box of the actions.
        capacity: Most transitions kept; the oldest are overwritten first.

    Attributes:
        observation_space: The Box of the stored rows (for a Dict, the flat Box).
        observation_codec: The codec of a Dict observation space, ``None`` for a Box.
        skipped_nonfinite: Transitions left out because they were not finite (``nonfinite="skip"``).
    """

    def __init__(
        self, observation_space: gym.Space[Any] | ObservationCodec, action_space: gym.Space[Any], capacity: int = 1_000_000
    ) -> None:
        if isinstance(observation_space, gym.spaces.Box):
            self.observation_space, self.observation_codec = observation_space, None
        else:
            self.observation_space, self.observation_codec = observation_codec(observation_space, "dataset observation space")
        self.action_space = require_box(action_space, "dataset action space")
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be a positive int, got {capacity!r}")
        self.capacity = capacity
        n, m = self.observation_space.shape[0], self.action_space.shape[0]
        self._data = {
            "obs": np.zeros((capacity, n), np.float32),
            "action": np.zeros((capacity, m), np.float32),
            "next_obs": np.zeros((capacity, n), np.float32),
            "reward": np.zeros(capacity, np.float32),
            "terminated": np.zeros(capacity, bool),
            "truncated": np.zeros(capacity, bool),
            "episode": np.zeros(capacity, np.int64),
            "step": np.zeros(capacity, np.int64),
        }
        self._ptr = 0
        self._size = 0
        self._episode = 0
        self._step = 0
        self._starts_cache: dict[int, np.ndarray] = {}
        self._row = np.zeros(2 * n + m + 1)  # float64: one transition, checked before it is stored as float32
        self.skipped_nonfinite = 0

    def check_env_observations(self, space: gym.Space[Any], source: str = "the dataset") -> None:
        """Raise ``SpaceMismatchError`` unless an env of observation ``space`` can add to this dataset."""
        if isinstance(space, gym.spaces.Dict):
            if self.observation_codec is None:
                raise SpaceMismatchError(
                    f"the env has Dict observations (keys {list(space.spaces)}) but {source} stores Box observations; "
                    "make it with the env's observation space"
                )
            self.observation_codec.check_space(space, "observations", source)
        elif self.observation_codec is not None:
            raise SpaceMismatchError(
                f"{source} stores Dict observations (keys {list(self.observation_codec.keys)}), "
                f"the env has a {type(space).__name__} observation space"
            )

    # -- adding -------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._size

    @property
    def episode(self) -> int:
        """Id of the episode the next transition belongs to."""
        return self._episode

    def end_episode(self) -> None:
        """Close the current episode (e.g. on a reset without termination); no-op if it is empty."""
        if self._step > 0:
            self._episode += 1
            self._step = 0

    def begin_episode(self, step: int = 0) -> None:
        """Close the current episode and start the next one at ``step`` (one whose start was cut off)."""
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"step must be an int >= 0, got {step!r}")
        self.end_episode()
        self._step = step

    def add(
        self,
        obs: Any,
        action: Any,
        next_obs: Any,
        reward: float,
        terminated: bool,
        truncated: bool,
        *,
        nonfinite: NonFinitePolicy = "raise",
    ) -> None:
        """Append one transition; a terminated or truncated one closes the episode.

        With a Dict observation space, ``obs`` and ``next_obs`` are dicts (or already flat rows).

        Args:
            obs: ``(n,)`` (or a dict) the observation the action was taken in.
            action: ``(m,)`` the executed action.
            next_obs: ``(n,)`` (or a dict) the observation after it.
            reward: The reward.
            terminated: Whether the episode terminated with it.
            truncated: Whether it was truncated with it.
            nonfinite: ``"raise"``: a transition with NaN, inf or a value beyond float32's range
                raises; ``"skip"``: it is left out and counted in :attr:`skipped_nonfinite`
                (it still takes its step: the next transition does not chain to the previous one).

        Raises:
            NonFiniteDataError: (``nonfinite="raise"``) naming the row, the field and the entry.
            SpaceMismatchError: of other shapes than the spaces'.
        """
        check_nonfinite_policy(nonfinite)
        n, m = self.observation_space.shape[0], self.action_space.shape[0]
        codec = self.observation_codec
        if codec is not None:
            obs = codec.flatten(obs) if isinstance(obs, dict) else obs
            next_obs = codec.flatten(next_obs) if isinstance(next_obs, dict) else next_obs
        obs, action, next_obs = np.asarray(obs), np.asarray(action), np.asarray(next_obs)
        if obs.shape != (n,) or next_obs.shape != (n,) or action.shape != (m,):
            raise SpaceMismatchError(
                f"transition shapes obs {obs.shape}, action {action.shape}, next_obs {next_obs.shape}; "
                f"expected ({n},), ({m},), ({n},)"
            )
        row = self._row
        try:
            row[:n], row[n : n + m], row[n + m : 2 * n + m], row[-1] = obs, action, next_obs, reward
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"expected numbers in a transition, got obs {obs!r}, action {action!r}, reward {reward!r} ({exc})"
            ) from exc
        if not row.dot(row) <= _FLOAT32_MAX_SQUARED and not np.abs(row).max() <= FLOAT32_MAX:  # NaN compares False
            fields = {"obs": row[:n], "action": row[n : n + m], "next_obs": row[n + m : 2 * n + m], "reward": row[-1:]}
            bad = next(name for name, values in fields.items() if nonfinite_rows(values[None]).any())
            if nonfinite == "raise":
                at = min(self._size, self.capacity - 1)
                raise NonFiniteDataError(
                    f"the transition added as row {at} (episode {self._episode}, step {self._step}) is not finite: "
                    f"{self.describe_entry(bad, fields[bad])}; expected finite obs, action, next_obs and reward "
                    '— leave it out, or add with nonfinite="skip" (counted in skipped_nonfinite)'
                )
            self.skip(terminated, truncated)
            return
        i = self._ptr
        d = self._data
        d["obs"][i], d["action"][i], d["next_obs"][i] = obs, action, next_obs
        d["reward"][i], d["terminated"][i], d["truncated"][i] = reward, terminated, truncated
        d["episode"][i], d["step"][i] = self._episode, self._step
        self._ptr = (i + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)
        self._step += 1
        self._starts_cache.clear()
        if terminated or truncated:
            self.end_episode()

    def skip(self, terminated: bool = False, truncated: bool = False) -> None:
        """Count a transition of the current episode left out (not finite): it takes its step, so nothing chains across it."""
        self.skipped_nonfinite += 1
        self._step += 1
        if terminated or truncated:
            self.end_episode()

    def describe_entry(self, field: str, values: Any) -> str:
        """``"obs['observation'][1] = nan"``: the first entry of one row of ``field`` that is not finite.

        Args:
            field: ``"obs"``, ``"action"``, ``"next_obs"`` or ``"reward"``.
            values: That row (flat, as stored).
        """
        flat = np.atleast_1d(np.asarray(values, dtype=np.float64)).reshape(-1)
        bad = np.flatnonzero(~(np.abs(flat) <= FLOAT32_MAX))
        j = int(bad[0]) if len(bad) else 0
        codec = self.observation_codec
        if field == "reward":
            name = "reward"
        elif field in ("obs", "next_obs") and codec is not None:
            key = next(k for k in codec.keys if codec.slices[k].start <= j < codec.slices[k].stop)
            name = f"{field}[{key!r}][{j - codec.slices[key].start}]"
        else:
            name = f"{field}[{j}]"
        value = flat[j]
        return f"{name} = {float(value)!r}" + (" (beyond float32's range, stored as inf)" if np.isfinite(value) else "")

    def nonfinite_rows(self) -> np.ndarray:
        """``(size,)`` bool, in insertion order: the rows whose obs, action, next_obs or reward are not finite.

        Every way in refuses them (or skips them), so this is all ``False`` unless the arrays were changed by hand.
        """
        order = self._order()
        bad = np.zeros(len(order), bool)
        for name in FLOAT_FIELDS:
            bad |= nonfinite_rows(self._data[name][order])
        return bad

    def first_nonfinite(self, arrays: dict[str, np.ndarray], bad: np.ndarray, source: str) -> str:
        """The message naming the first row flagged in ``bad`` of ``arrays``: its row, episode, step and entry."""
        row = int(np.flatnonzero(bad)[0])
        field = next(name for name in FLOAT_FIELDS if nonfinite_rows(arrays[name][row : row + 1]).any())
        where = f"row {row}"
        if "episode" in arrays:
            where += f" (episode {int(arrays['episode'][row])}, step {int(arrays['step'][row])})"
        return (
            f"{source}: {where} is not finite: {self.describe_entry(field, arrays[field][row])} "
            f"({int(bad.sum())} such row(s)); expected finite obs, action, next_obs and reward"
        )

    def check_finite(self, source: str = "the dataset") -> None:
        """Raise unless every stored transition is finite (the check :func:`~residual_mppi_gym.dynamics.train_dynamics` runs).

        Raises:
            NonFiniteDataError: naming the first such row (its episode and step), the field and the entry.
        """
        bad = self.nonfinite_rows()
        if bad.any():
            raise NonFiniteDataError(
                self.first_nonfinite(self.arrays(), bad, source) + ' — drop them with drop_nonfinite() or nonfinite="skip"'
            )

    def drop_nonfinite(self) -> TransitionDataset:
        """A copy without the rows that are not finite (counted in its :attr:`skipped_nonfinite`); episodes and steps kept."""
        arrays, bad = self.arrays(), self.nonfinite_rows()
        keep = ~bad
        copy = type(self)(self.observation_codec or self.observation_space, self.action_space, capacity=self.capacity)
        size = int(keep.sum())
        for name in _FIELDS:
            copy._data[name][:size] = arrays[name][keep]
        copy._size, copy._ptr = size, size % copy.capacity
        copy._episode, copy._step = self._episode, self._step
        copy.skipped_nonfinite = self.skipped_nonfinite + int(bad.sum())
        return copy

    def extend(self, other: TransitionDataset, *, nonfinite: NonFinitePolicy = "raise") -> int:
        """Append every transition of ``other`` (same spaces), as new episodes.

        Args:
            other: The transitions.
            nonfinite: ``"raise"``: refuse ``other`` (nothing is added) if a row is not finite;
                ``"skip"``: leave those rows out, counted in :attr:`skipped_nonfinite`.

        Returns:
            The number of rows left out.

        Raises:
            NonFiniteDataError: (``nonfinite="raise"``) naming the first such row of ``other``, its field and entry.
            SpaceMismatchError: ``other`` was made for other spaces.
        """
        check_nonfinite_policy(nonfinite)
        codec = self.observation_codec
        if other.observation_codec is not None:
            check_stored_observations(
                codec.space if codec else self.observation_space, {}, other.observation_codec.to_dict(), "the other dataset"
            )
        elif codec is not None:
            codec.check_space(other.observation_space, "observations", "the other dataset")
        else:
            check_space_dict(self.observation_space, space_to_dict(other.observation_space), "observations", "the other dataset")
        check_space_dict(self.action_space, space_to_dict(other.action_space), "actions", "the other dataset")
        arrays, bad = other.arrays(), other.nonfinite_rows()
        if nonfinite == "raise" and bad.any():
            raise NonFiniteDataError(
                other.first_nonfinite(arrays, bad, "the other dataset") + ' — nothing was added; extend with nonfinite="skip"'
            )
        self.end_episode()
        last = None
        for i in range(len(other)):
            if last is not None and arrays["episode"][i] != last:
                self.end_episode()
            last = arrays["episode"][i]
            if bad[i]:
                self.skip(bool(arrays["terminated"][i]), bool(arrays["truncated"][i]))
                continue
            self.add(arrays["obs"][i], arrays["action"][i], arrays["next_obs"][i], float(arrays["reward"][i]),
                     bool(arrays["terminated"][i]), bool(arrays["truncated"][i]))  # fmt: skip
        self.end_episode()
        return int(bad.sum())

    # -- reading ------------------------------------------------------------------------
    def _order(self) -> np.ndarray:
        """Slot indices in insertion order, oldest first."""
        return (self._ptr - self._size + np.arange(self._size)) % self.capacity

    def arrays(self) -> dict[str, np.ndarray]:
        """All fields in insertion order (copies), ``(size, ...)`` each."""
        order = self._order()
        return {k: v[order] for k, v in self._data.items()}

    def window_starts(self, horizon: int) -> np.ndarray:
        """Slot indices where a window of ``horizon`` consecutive same-episode steps starts."""
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        if horizon not in self._starts_cache:
            order = self._order()
            if len(order) < horizon:
                starts = np.zeros(0, np.int64)
            else:
                ep, st = self._data["episode"][order], self._data["step"][order]
                breaks = np.concatenate([[0], ((ep[1:] != ep[:-1]) | (st[1:] != st[:-1] + 1)).astype(np.int64)])
                cum = np.cumsum(breaks)  # a window p..p+H-1 is clean if no break lies in (p, p+H-1]
                first = np.arange(len(order) - horizon + 1)
                clean = cum[first + horizon - 1] - cum[first] == 0
                starts = order[first[clean]]
            self._starts_cache[horizon] = starts
        return self._starts_cache[horizon]

    def num_windows(self, horizon: int) -> int:
        """How many windows of ``horizon`` steps the data holds."""
        return len(self.window_starts(horizon))

    def episode_ids(self) -> np.ndarray:
        """Sorted ids of the episodes present."""
        return np.unique(self._data["episode"][self._order()])

    def terminated_episodes(self) -> int:
        """Episodes present that ended by termination (a fall), not by truncation or the data's end."""
        order = self._order()
        return len(np.unique(self._data["episode"][order][self._data["terminated"][order]]))

    def windows(self, starts: np.ndarray, horizon: int, device: torch.device | str = "cpu") -> WindowBatch:
        """Gather the windows beginning at slot indices ``starts`` (from :meth:`window_starts`)."""
        idx = (np.asarray(starts)[:, None] + np.arange(horizon)[None, :]) % self.capacity  # (B, H)
        d = self._data

        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(x, device=device)

        return WindowBatch(obs=t(d["obs"][idx[:, 0]]), actions=t(d["action"][idx]), next_obs=t(d["next_obs"][idx]))

    def sample_windows(
        self, batch_size: int, horizon: int, rng: np.random.Generator, starts: np.ndarray | None = None
    ) -> WindowBatch:
        """``batch_size`` windows drawn uniformly (with replacement) from ``starts`` (default: all)."""
        starts = self.window_starts(horizon) if starts is None else starts
        if len(starts) == 0:
            raise ValueError(f"the dataset holds no window of {horizon} consecutive steps ({len(self)} transitions)")
        return self.windows(starts[rng.integers(0, len(starts), batch_size)], horizon)

    def episode_of(self, slots: np.ndarray) -> np.ndarray:
        """Episode ids of the given slots."""
        episodes: np.ndarray = self._data["episode"][np.asarray(slots)]
        return episodes

    # -- Minari -------------------------------------------------------------------------
    def to_minari(self, dataset_id: str, **kwargs: Any) -> Any:
        """Write this dataset as a new local Minari dataset (needs the ``minari`` extra).

        Each episode becomes one Minari episode (its ``obs`` then the last ``next_obs``); episode
        steps, a Dict codec and ``metadata=`` (e.g. the collector's ``noise_metadata()``) go to
        ``metadata["residual_mppi_gym"]``. Keywords: ``env``, ``metadata``, ``algorithm_name``,
        ``author``, ``description`` (:func:`residual_mppi_gym.dynamics.minari_format.to_minari`).

        Returns:
            The ``minari.MinariDataset``.
        """
        from residual_mppi_gym.dynamics import minari_format

        return minari_format.to_minari(self, dataset_id, **kwargs)

    @classmethod
    def from_minari(cls, dataset: Any, capacity: int | None = None, *, nonfinite: NonFinitePolicy = "raise") -> TransitionDataset:
        """Read a local Minari dataset (its id, or a ``minari.MinariDataset``) (needs the ``minari`` extra).

        ``nonfinite="skip"`` leaves out the steps that are not finite (counted in
        :attr:`skipped_nonfinite`) instead of raising
        (:func:`residual_mppi_gym.dynamics.minari_format.from_minari`).
        """
        from residual_mppi_gym.dynamics import minari_format

        return minari_format.from_minari(dataset, cls, capacity, nonfinite=nonfinite)

    # -- files --------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the dataset to ``path`` (``.npz``) atomically: a crash leaves the old file intact."""
        meta = {
            "format": FORMAT,
            "observation_space": space_to_dict(self.observation_space),
            "action_space": space_to_dict(self.action_space),
            "capacity": self.capacity,
            "episode": self._episode,
            "step": self._step,
        }
        if self.observation_codec is not None:
            meta.update(format=FORMAT_DICT, observation_codec=self.observation_codec.to_dict())
        meta["package_version"] = __version__
        arrays: dict[str, Any] = self.arrays()  # Any: numpy's stubs type **kwds of savez like its keywords
        meta[CHECKSUM_KEY] = content_digest({"meta": json.loads(json.dumps(meta)), "arrays": arrays})
        buffer = io.BytesIO()
        np.savez(buffer, meta=np.array(json.dumps(meta)), **arrays)
        atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        observation_space: gym.Space[Any] | ObservationCodec | None = None,
        action_space: gym.Space[Any] | None = None,
        capacity: int | None = None,
        *,
        nonfinite: NonFinitePolicy = "raise",
    ) -> TransitionDataset:
        """Read a dataset written by :meth:`save`.

        Args:
            path: The ``.npz`` file.
            observation_space: If given, the file must have been made for it (a Dict, or an
                ``ObservationCodec``, for a Dict dataset).
            action_space: If given, the file must have been made for it.
            capacity: New capacity (default: the saved one; never below the saved size).
            nonfinite: ``"raise"``: refuse a file holding a row that is not finite; ``"skip"``:
                leave those rows out, counted in :attr:`skipped_nonfinite`.

        Raises:
            CorruptFileError: the file is unreadable, truncated, altered after it was written (its
                checksum does not match) or not a dataset.
            NonFiniteFileError: (a ``CorruptFileError`` and a ``NonFiniteDataError``) with
                ``nonfinite="raise"``, a row holds NaN or inf: named with its episode, step, field and entry.
            SpaceMismatchError: it was made for other spaces.
        """
        check_nonfinite_policy(nonfinite)
        try:
            with np.load(path, allow_pickle=False) as f:
                meta = json.loads(str(f["meta"]))
                arrays = {k: f[k] for k in _FIELDS}
        except FileNotFoundError:
            raise
        except Exception as exc:  # a damaged .npz raises many types (BadZipFile, ValueError, tokenize.TokenError, ...)
            raise CorruptFileError(f"{path} is not a readable TransitionDataset file ({type(exc).__name__}: {exc})") from exc
        if not isinstance(meta, dict):
            raise CorruptFileError(f"{path}: its meta entry should be a JSON object, got {type(meta).__name__}")
        checked: dict[str, Any] = {"meta": meta, "arrays": arrays}
        if CHECKSUM_KEY in meta:
            checked[CHECKSUM_KEY] = meta.pop(CHECKSUM_KEY)
        verify(checked, path, "TransitionDataset")  # one without a checksum only inside allow_unverified()
        if meta.get("format") not in (FORMAT, FORMAT_DICT):
            raise CorruptFileError(f"{path} has format {meta.get('format')!r}, expected {FORMAT!r} or {FORMAT_DICT!r}")
        missing = [k for k in ("observation_space", "action_space", "capacity", "episode", "step") if k not in meta]
        if missing:
            raise CorruptFileError(f"{path}: the TransitionDataset file's meta lacks the entries {missing}")
        obs_d, act_d = meta["observation_space"], meta["action_space"]
        codec_d = meta.get("observation_codec")
        if (codec_d is None) != (meta["format"] == FORMAT):
            raise CorruptFileError(
                f"{path}: format {meta['format']!r} but observation_codec is {'absent' if codec_d is None else 'present'}"
            )
        if observation_space is not None:
            if isinstance(observation_space, (gym.spaces.Dict, ObservationCodec)) or codec_d is not None:
                check_stored_observations(observation_space, obs_d, codec_d, str(path))
            else:
                check_space_dict(require_box(observation_space, "observation space"), obs_d, "observations", str(path))
        if action_space is not None:
            check_space_dict(require_box(action_space, "action space"), act_d, "actions", str(path))
        obs_space = space_from_dict(obs_d) if codec_d is None else ObservationCodec.from_dict(codec_d)
        act_space = space_from_dict(act_d)
        size = len(arrays["obs"])
        if any(len(a) != size for a in arrays.values()):
            raise CorruptFileError(f"{path}: fields have different lengths")
        numeric = {name: str(arrays[name].dtype) for name in FLOAT_FIELDS if arrays[name].dtype.kind not in "fiub"}
        if numeric:
            raise CorruptFileError(f"{path}: expected numeric arrays, got the dtypes {numeric}")
        data = cls(obs_space, act_space, capacity=max(capacity or meta["capacity"], size, 1))
        bad = np.zeros(size, bool)
        for name in FLOAT_FIELDS:
            bad |= nonfinite_rows(arrays[name])
        if bad.any():
            if nonfinite == "raise":
                raise NonFiniteFileError(
                    data.first_nonfinite(arrays, bad, str(path))
                    + ' — nothing was loaded; load with nonfinite="skip" to leave those rows out'
                )
            arrays = {name: values[~bad] for name, values in arrays.items()}
            size = len(arrays["obs"])
            data.skipped_nonfinite = int(bad.sum())
        for k in _FIELDS:
            data._data[k][:size] = arrays[k]
        data._size, data._ptr = size, size % data.capacity
        data._episode, data._step = int(meta["episode"]), int(meta["step"])
        return data
