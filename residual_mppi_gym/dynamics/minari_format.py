"""A :class:`~residual_mppi_gym.dynamics.TransitionDataset` to and from a local Minari dataset.

`Minari <https://minari.farama.org>`_ is Farama's format for offline-RL datasets: episodes of
``T + 1`` observations, ``T`` actions, rewards, terminations and truncations. A
``TransitionDataset`` stores transitions with their episode id and step, so each of its
episodes is one Minari episode: its observations are the episode's ``obs`` then the last
``next_obs``. What Minari has no field for is kept in the dataset's metadata under
``"residual_mppi_gym"`` (JSON): the format tag, each episode's first step (an episode the ring
buffer cut at its start begins later than step 0), the observation codec of a Dict dataset, and
what the caller adds, such as the collector's noise (:meth:`ExplorationNoiseCollector.noise_metadata
<residual_mppi_gym.wrappers.ExplorationNoiseCollector.noise_metadata>`).

Dict observations are written as Minari Dict observations (one array per key), and read back
into the codec's flat rows. Datasets are local: Minari's root is ``MINARI_DATASETS_PATH``
(default ``~/.minari/datasets``); nothing is downloaded.

Reading checks what a file claims before trusting it: ``total_steps`` (which sizes the buffer)
against the steps its episodes hold and :data:`MAX_TOTAL_STEPS`; every episode's arrays against
the stored ``observation_space`` and ``action_space`` (shapes and dtypes); and every step's
observations, action and reward for NaN and inf (refused, or left out with ``nonfinite="skip"``).

Collecting straight into Minari with its ``DataCollector`` works too: put the noise collector
*outside* it, so that Minari records the executed (noisy) action,
``ExplorationNoiseCollector(DataCollector(env), prior=model)``, then
``data_collector.create_dataset(...)`` and :func:`add_metadata` with the collector's
``noise_metadata()``.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import CorruptFileError, NonFiniteFileError, SpaceMismatchError
from residual_mppi_gym.spaces.codec import ObservationCodec
from residual_mppi_gym.utils.finite import NonFinitePolicy, check_nonfinite_policy, nonfinite_rows

if TYPE_CHECKING:  # dataset.py's to_minari / from_minari call this module: no import back at run time
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

#: The key of the package's entry in a Minari dataset's metadata.
METADATA_KEY = "residual_mppi_gym"
#: Its format tag.
FORMAT = "residual_mppi_gym.TransitionDataset.minari/1"
#: The most steps a Minari dataset read here may claim (its ``total_steps`` sizes the buffer): 10⁹.
MAX_TOTAL_STEPS = 10**9


def _minari() -> Any:
    try:
        return importlib.import_module("minari")  # Any: minari ships no type information
    except ImportError as exc:
        raise ImportError("Minari datasets need the minari package: pip install 'residual-mppi-gym[minari]'") from exc


def _episodes(data: TransitionDataset) -> list[dict[str, np.ndarray]]:
    """Each episode's arrays, in order; raises if an episode's observations do not chain."""
    arrays = data.arrays()
    episodes = []
    ids = arrays["episode"]
    bounds = np.flatnonzero(np.diff(ids)) + 1
    for rows in np.split(np.arange(len(ids)), bounds):
        if len(rows) == 0:
            continue
        obs, next_obs = arrays["obs"][rows], arrays["next_obs"][rows]
        if len(rows) > 1 and not np.array_equal(obs[1:], next_obs[:-1]):
            t = int(np.flatnonzero(np.any(obs[1:] != next_obs[:-1], axis=1))[0])
            raise ValueError(
                f"episode {int(ids[rows[0]])} does not chain at its step {int(arrays['step'][rows[t]])}: next_obs there "
                "differs from the following obs, which Minari's T+1 observations per episode cannot hold "
                "(call end_episode() between transitions that do not follow each other)"
            )
        episodes.append({name: arrays[name][rows] for name in arrays} | {"observations": np.vstack([obs, next_obs[-1:]])})
    return episodes


def to_minari(
    data: TransitionDataset,
    dataset_id: str,
    *,
    env: str | gym.Env[Any, Any] | gym.envs.registration.EnvSpec | None = None,
    metadata: Mapping[str, Any] | None = None,
    algorithm_name: str | None = None,
    author: str | None = None,
    description: str | None = None,
) -> Any:
    """Write ``data`` as a new local Minari dataset.

    Args:
        data: The transitions.
        dataset_id: Minari's id, ``"[namespace/]name-v<version>"`` (e.g. ``"pendulum/noisy-v0"``).
        env: The env (an id, an env or a spec) Minari records for ``recover_environment``;
            ``None`` records none.
        metadata: JSON-able extra entries kept under ``metadata["residual_mppi_gym"]`` (e.g.
            ``collector.noise_metadata()``).
        algorithm_name: Minari's field (default ``"residual_mppi_gym.TransitionDataset"``).
        author: Minari's field.
        description: Minari's field (default: how many transitions and episodes).

    Returns:
        The ``minari.MinariDataset``.

    Raises:
        ImportError: without the ``minari`` package.
        ValueError: an empty dataset, or an episode whose ``next_obs`` and following ``obs`` differ.
    """
    minari = _minari()
    episode_buffer = importlib.import_module("minari.data_collector").EpisodeBuffer

    if len(data) == 0:
        raise ValueError("the dataset is empty: there is nothing to write to Minari")
    codec = data.observation_codec
    obs_space: gym.Space[Any] = codec.space if codec is not None else data.observation_space
    buffers, first_steps = [], []
    for i, ep in enumerate(_episodes(data)):
        observations: Any = ep["observations"]
        if codec is not None:
            observations = {key: np.stack([codec.unflatten(row)[key] for row in ep["observations"]])
                            for key in codec.space.spaces}  # fmt: skip
        buffers.append(
            episode_buffer(
                id=i,
                observations=observations,
                actions=ep["action"],
                rewards=ep["reward"].astype(np.float64),
                terminations=ep["terminated"],
                truncations=ep["truncated"],
                infos={},
            )
        )
        first_steps.append(int(ep["step"][0]))
    entry = {
        "format": FORMAT,
        "first_steps": first_steps,
        "observation_codec": codec.to_dict() if codec is not None else None,
        **dict(metadata or {}),
    }
    dataset = minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env,
        algorithm_name=algorithm_name or "residual_mppi_gym.TransitionDataset",
        author=author,
        description=description or f"{len(data)} transitions in {len(buffers)} episodes, from residual_mppi_gym",
        observation_space=obs_space,
        action_space=data.action_space,
    )
    add_metadata(dataset, entry)
    return dataset


def add_metadata(dataset: Any, entry: Mapping[str, Any]) -> None:
    """Merge ``entry`` (JSON-able) into a Minari dataset's ``metadata["residual_mppi_gym"]``."""
    current = package_metadata(dataset)
    dataset.storage.update_metadata({METADATA_KEY: json.dumps({**current, **dict(entry)})})


def package_metadata(dataset: Any) -> dict[str, Any]:
    """The dataset's ``metadata["residual_mppi_gym"]`` as a dict (empty if it has none)."""
    raw = dataset.storage.metadata.get(METADATA_KEY)
    if raw is None:
        return {}
    value = json.loads(raw) if isinstance(raw, str) else raw
    if not isinstance(value, dict):
        raise ValueError(f"metadata[{METADATA_KEY!r}] should be a JSON object, got {type(value).__name__}")
    return value


def _source(dataset: Any) -> str:
    """``Minari dataset 'id' (path)``: how messages name the file."""
    path = getattr(getattr(dataset, "storage", None), "data_path", None)
    name = getattr(dataset, "id", None)
    return f"Minari dataset {name!r}" + (f" ({path})" if path is not None else "")


def _check_array(values: Any, space: gym.spaces.Box, length: int, what: str, source: str) -> np.ndarray:
    """``values`` as an array of ``length`` rows of ``space``'s shape and a dtype castable to its own.

    Raises:
        CorruptFileError: of another shape, or of a dtype that is not a number of the space's kind.
    """
    array = np.asarray(values)
    expected = (length, *space.shape)
    if array.dtype.kind not in "biuf" or not np.can_cast(array.dtype, space.dtype, casting="same_kind"):
        raise CorruptFileError(
            f"{source}: {what} have dtype {array.dtype}, expected numbers of the stored space's dtype {space.dtype} "
            "— the file's arrays do not fit its observation_space/action_space"
        )
    if array.shape != expected:
        raise CorruptFileError(
            f"{source}: {what} have shape {array.shape}, expected {expected} ({length} rows of the stored space {space}) "
            "— the file's arrays do not fit its observation_space/action_space"
        )
    return array


def _check_episode(episode: Any, obs_space: gym.Space[Any], act_space: gym.spaces.Box, index: int, source: str) -> int:
    """The number of steps of one episode, after checking its arrays against the stored spaces.

    Raises:
        CorruptFileError: naming the episode and the array that does not fit.
    """
    where = f"{source}, episode {index}"
    actions = np.asarray(episode.actions)
    if actions.ndim == 0:
        raise CorruptFileError(f"{where}: actions have shape (), expected (T, *{act_space.shape})")
    steps = len(actions)
    _check_array(actions, act_space, steps, f"episode {index}'s actions", source)
    for name in ("rewards", "terminations", "truncations"):
        values = np.asarray(getattr(episode, name))
        if values.shape != (steps,) or values.dtype.kind not in "biuf":
            raise CorruptFileError(
                f"{where}: {name} have shape {values.shape} and dtype {values.dtype}, expected ({steps},) numbers "
                f"(one per action)"
            )
    observations = episode.observations
    if isinstance(obs_space, gym.spaces.Dict):
        if not isinstance(observations, Mapping) or set(observations) != set(obs_space.spaces):
            got = sorted(observations) if isinstance(observations, Mapping) else type(observations).__name__
            expected = sorted(obs_space.spaces)
            raise CorruptFileError(f"{where}: observations have keys {got}, expected the stored space's {expected}")
        for key, part in obs_space.spaces.items():
            what = f"episode {index}'s observations[{key!r}]"
            _check_array(observations[key], cast(gym.spaces.Box, part), steps + 1, what, source)
    else:
        _check_array(observations, cast(gym.spaces.Box, obs_space), steps + 1, f"episode {index}'s observations", source)
    return steps


def from_minari(
    dataset: Any, cls: type[TransitionDataset], capacity: int | None = None, *, nonfinite: NonFinitePolicy = "raise"
) -> TransitionDataset:
    """Read a Minari dataset (an id of a local dataset, or a ``MinariDataset``) into a ``TransitionDataset``.

    Any Minari dataset of Box actions and Box or Dict-of-Box observations reads; one written by
    :func:`to_minari` comes back with its episodes, steps, terminations and truncations.

    Args:
        dataset: A local dataset id or a ``minari.MinariDataset``.
        cls: The dataset class to make (``TransitionDataset``).
        capacity: The new dataset's capacity (default: its number of transitions).
        nonfinite: ``"raise"``: refuse a step whose observation, next observation, action or
            reward holds NaN or inf; ``"skip"``: leave it out, counted in the new dataset's
            ``skipped_nonfinite``.

    Raises:
        ImportError: without the ``minari`` package.
        SpaceMismatchError: actions that are not a Box, observations neither Box nor Dict of Boxes.
        CorruptFileError: ``total_steps`` is not the number of steps its episodes hold, or above
            :data:`MAX_TOTAL_STEPS`; an episode's arrays do not fit the stored spaces (shape, dtype).
        NonFiniteFileError: (with ``nonfinite="raise"``) a step is not finite: named with its
            episode, step, field (and key of a Dict observation) and entry.
    """
    check_nonfinite_policy(nonfinite)
    minari = _minari()
    if isinstance(dataset, str):
        dataset = minari.load_dataset(dataset)
    source = _source(dataset)
    entry = package_metadata(dataset)
    obs_space, act_space = dataset.observation_space, dataset.action_space
    if not isinstance(act_space, gym.spaces.Box):
        raise SpaceMismatchError(f"a TransitionDataset needs Box actions, the Minari dataset has {act_space}")
    codec: ObservationCodec | None = None
    if isinstance(obs_space, gym.spaces.Dict):
        stored = entry.get("observation_codec")
        codec = ObservationCodec.from_dict(stored) if stored else ObservationCodec(obs_space)
    elif not isinstance(obs_space, gym.spaces.Box):
        raise SpaceMismatchError(f"a TransitionDataset needs Box or Dict observations, the Minari dataset has {obs_space}")
    try:
        claimed = dataset.total_steps
        valid = not isinstance(claimed, bool) and int(claimed) == claimed and 0 <= claimed <= MAX_TOTAL_STEPS
    except (TypeError, ValueError, KeyError):
        claimed, valid = "unreadable", False
    if not valid:
        raise CorruptFileError(
            f"{source}: its metadata claims total_steps={claimed!r}, expected an integer in [0, {MAX_TOTAL_STEPS}] "
            "(it sizes the buffer) — the metadata is damaged or the dataset is too large to read at once"
        )
    episodes = list(dataset.iterate_episodes())
    total = sum(_check_episode(episode, obs_space, act_space, i, source) for i, episode in enumerate(episodes))
    if total != int(claimed):
        raise CorruptFileError(
            f"{source}: its metadata claims total_steps={int(claimed)}, but its {len(episodes)} episodes hold {total} steps "
            "— the metadata is damaged or was edited"
        )
    data = cls(codec if codec is not None else obs_space, act_space, capacity=max(capacity or total, total, 1))
    first_steps = entry.get("first_steps", [])
    for i, episode in enumerate(episodes):
        observations = episode.observations
        steps = len(episode.actions)
        if codec is not None:
            rows = np.stack([codec.flatten({k: observations[k][t] for k in observations}) for t in range(steps + 1)])
        else:
            rows = np.asarray(observations).reshape(steps + 1, -1)
        actions, rewards = np.asarray(episode.actions).reshape(steps, -1), np.asarray(episode.rewards)
        first = int(first_steps[i]) if i < len(first_steps) else 0
        bad_obs, bad_action, bad_reward = nonfinite_rows(rows), nonfinite_rows(actions), nonfinite_rows(rewards)
        bad = bad_obs[:-1] | bad_obs[1:] | bad_action | bad_reward
        if nonfinite == "raise" and bad.any():
            t = int(np.flatnonzero(bad)[0])
            field, values = next((name, v) for name, v, flagged in (
                ("obs", rows[t], bad_obs[t]), ("next_obs", rows[t + 1], bad_obs[t + 1]),
                ("action", actions[t], bad_action[t]), ("reward", rewards[t], bad_reward[t])) if flagged)  # fmt: skip
            raise NonFiniteFileError(
                f"{source}: episode {i} (id {episode.id}), step {first + t} is not finite: {data.describe_entry(field, values)} "
                f"({int(bad.sum())} such step(s) in it); expected finite observations, actions and rewards "
                '— read it with nonfinite="skip" to leave such steps out (counted in skipped_nonfinite)'
            )
        data.begin_episode(first)  # a cut episode starts later
        for t in range(steps):
            terminated, truncated = bool(episode.terminations[t]), bool(episode.truncations[t])
            if bad[t]:
                data.skip(terminated, truncated)
            else:
                data.add(rows[t], actions[t], rows[t + 1], float(rewards[t]), terminated, truncated)
        data.end_episode()
    return data
