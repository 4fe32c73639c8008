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
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import SpaceMismatchError
from residual_mppi_gym.spaces.codec import ObservationCodec

if TYPE_CHECKING:  # dataset.py's to_minari / from_minari call this module: no import back at run time
    from residual_mppi_gym.dynamics.dataset import TransitionDataset

#: The key of the package's entry in a Minari dataset's metadata.
METADATA_KEY = "residual_mppi_gym"
#: Its format tag.
FORMAT = "residual_mppi_gym.TransitionDataset.minari/1"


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


def from_minari(dataset: Any, cls: type[TransitionDataset], capacity: int | None = None) -> TransitionDataset:
    """Read a Minari dataset (an id of a local dataset, or a ``MinariDataset``) into a ``TransitionDataset``.

    Any Minari dataset of Box actions and Box or Dict-of-Box observations reads; one written by
    :func:`to_minari` comes back with its episodes, steps, terminations and truncations.

    Args:
        dataset: A local dataset id or a ``minari.MinariDataset``.
        cls: The dataset class to make (``TransitionDataset``).
        capacity: The new dataset's capacity (default: its number of transitions).

    Raises:
        ImportError: without the ``minari`` package.
        SpaceMismatchError: actions that are not a Box, observations neither Box nor Dict of Boxes.
    """
    minari = _minari()
    if isinstance(dataset, str):
        dataset = minari.load_dataset(dataset)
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
    total = int(dataset.total_steps)
    data = cls(codec if codec is not None else obs_space, act_space, capacity=max(capacity or total, total, 1))
    first_steps = entry.get("first_steps", [])
    for i, episode in enumerate(dataset.iterate_episodes()):
        observations = episode.observations
        if codec is not None:
            rows = np.stack(
                [codec.flatten({k: observations[k][t] for k in observations}) for t in range(len(episode.actions) + 1)]
            )
        else:
            rows = np.asarray(observations)
        data.begin_episode(int(first_steps[i]) if i < len(first_steps) else 0)  # a cut episode starts later
        for t in range(len(episode.actions)):
            data.add(rows[t], episode.actions[t], rows[t + 1], float(episode.rewards[t]),
                     bool(episode.terminations[t]), bool(episode.truncations[t]))  # fmt: skip
        data.end_episode()
    return data
