"""``VecNormalize`` statistics as arrays: written and read without pickle, a pickle only when trusted.

:func:`save_vec_normalize_npz` / :func:`read_vec_normalize_npz`: the statistics as arrays in
an ``.npz`` (``obs_rms`` mean/var/count, ``ret_rms``, ``clip_obs``, ``clip_reward``, ``gamma``,
``epsilon``, ``norm_obs``, ``norm_reward``, ``norm_obs_keys``, the spaces), read with
``np.load(allow_pickle=False)`` and rebuilt into a real SB3 ``VecNormalize`` (over a
``DummyVecEnv`` of stub envs with the right spaces, :class:`StatsOnlyEnv`), so code written for
the pickled one keeps working. The file carries a SHA-256 of its content
(:mod:`residual_mppi_gym.utils.integrity`). An ``.npz`` never needs trust: it cannot execute code.
A ``VecNormalize`` ``.pkl`` is a pickle: :func:`load_vec_normalize` reads one only with
``trusted=True`` (:func:`~residual_mppi_gym.priors.sb3_files.require_trusted`).
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.priors.sb3_files import require_trusted, space_description, space_from_description
from residual_mppi_gym.utils.integrity import seal, verify
from residual_mppi_gym.utils.io import atomic_path

#: The format tag of a statistics ``.npz`` (:func:`save_vec_normalize_npz`).
STATS_FORMAT = "residual_mppi_gym.vec_normalize/1"


class StatsOnlyEnv(gym.Env):
    """An env with only spaces: what a ``VecNormalize`` rebuilt from saved statistics wraps.

    Args:
        observation_space: The observation space the statistics were gathered in.
        action_space: The action space of that env.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(self, observation_space: gym.Space[Any], action_space: gym.Space[Any]) -> None:
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:  # noqa: D102
        raise RuntimeError("this VecNormalize holds saved statistics only; give it a real env with VecNormalize.set_venv")

    def step(self, action: Any) -> Any:  # noqa: D102
        raise RuntimeError("this VecNormalize holds saved statistics only; give it a real env with VecNormalize.set_venv")


def _rms_payload(rms: Any) -> tuple[dict[str, np.ndarray], float]:
    return {"mean": np.asarray(rms.mean, np.float64), "var": np.asarray(rms.var, np.float64)}, float(rms.count)


def save_vec_normalize_npz(vec_normalize: Any, path: str | os.PathLike[str]) -> None:
    """Write a ``VecNormalize``'s statistics and settings as arrays (no pickle), atomically.

    Args:
        vec_normalize: An SB3 ``VecNormalize`` (trained or frozen: its ``training`` is kept).
        path: The ``.npz`` to write.
    """
    obs_space = vec_normalize.observation_space
    keys: list[str] | None = None
    arrays: dict[str, np.ndarray] = {}
    counts: list[float] = []
    if vec_normalize.norm_obs:
        if isinstance(vec_normalize.obs_rms, Mapping):
            keys = list(vec_normalize.obs_rms)
            for i, key in enumerate(keys):
                parts, count = _rms_payload(vec_normalize.obs_rms[key])
                arrays |= {f"obs_{name}_{i}": value for name, value in parts.items()}
                counts.append(count)
        else:
            parts, count = _rms_payload(vec_normalize.obs_rms)
            arrays |= {f"obs_{name}": value for name, value in parts.items()}
            counts.append(count)
    ret, ret_count = _rms_payload(vec_normalize.ret_rms)
    meta = {
        "format": STATS_FORMAT,
        "observation_space": space_description(obs_space),
        "action_space": space_description(vec_normalize.action_space),
        "num_envs": int(vec_normalize.num_envs),
        "norm_obs": bool(vec_normalize.norm_obs),
        "norm_reward": bool(vec_normalize.norm_reward),
        "norm_obs_keys": None if vec_normalize.norm_obs_keys is None else list(vec_normalize.norm_obs_keys),
        "obs_rms_keys": keys,
        "obs_rms_count": counts,
        "ret_rms": {"mean": float(ret["mean"]), "var": float(ret["var"]), "count": ret_count},
        "clip_obs": float(vec_normalize.clip_obs),
        "clip_reward": float(vec_normalize.clip_reward),
        "gamma": float(vec_normalize.gamma),
        "epsilon": float(vec_normalize.epsilon),
        "training": bool(vec_normalize.training),
    }
    meta_json = json.dumps(meta, sort_keys=True)
    sealed = seal({"meta": meta_json, **arrays})
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            entries: dict[str, Any] = {k: np.asarray(v) for k, v in sealed.items()}  # Any: numpy types savez's **kwds oddly
            np.savez(f, **entries)


def read_vec_normalize_npz(path: str | os.PathLike[str], venv: Any | None = None) -> Any:
    """A real SB3 ``VecNormalize`` rebuilt from :func:`save_vec_normalize_npz`'s file, as saved.

    Args:
        path: The ``.npz``.
        venv: The vectorized env to wrap (spaces checked); default a ``DummyVecEnv`` of
            :class:`StatsOnlyEnv` stubs with the saved spaces (enough to normalize).

    Raises:
        CorruptFileError: the file is unreadable, altered, of another format, or inconsistent.
        FileNotFoundError: no such file.
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            payload = {key: f[key] for key in f.files}
    except FileNotFoundError:
        raise
    except Exception as exc:  # a damaged zip or a pickled array raise many types
        raise CorruptFileError(f"{path} is not a readable VecNormalize statistics file ({type(exc).__name__}: {exc})") from exc
    if "meta" not in payload or "sha256" not in payload:
        raise CorruptFileError(
            f"{path}: expected VecNormalize statistics with 'meta' and 'sha256' entries, got {sorted(payload)}"
        )
    body = {k: (str(v[()]) if k in ("meta", "sha256") else v) for k, v in payload.items()}
    verify(body, path, "VecNormalize statistics")
    try:
        meta = json.loads(body["meta"])
        if meta.get("format") != STATS_FORMAT:
            raise ValueError(f"format {meta.get('format')!r}, expected {STATS_FORMAT!r}")
        obs_space = space_from_description(meta["observation_space"], f"{path}'s observation space")
        act_space = space_from_description(meta["action_space"], f"{path}'s action space")
        if venv is None:
            venv = DummyVecEnv([functools.partial(StatsOnlyEnv, obs_space, act_space) for _ in range(int(meta["num_envs"]))])
        elif venv.observation_space != obs_space:
            raise CorruptFileError(
                f"{path}: statistics for observations in {obs_space}, got an env observing {venv.observation_space}"
            )
        vec = VecNormalize(
            venv,
            training=bool(meta["training"]),
            norm_obs=bool(meta["norm_obs"]),
            norm_reward=bool(meta["norm_reward"]),
            clip_obs=float(meta["clip_obs"]),
            clip_reward=float(meta["clip_reward"]),
            gamma=float(meta["gamma"]),
            epsilon=float(meta["epsilon"]),
            norm_obs_keys=meta["norm_obs_keys"],
        )
        if vec.norm_obs:
            keys, counts = meta["obs_rms_keys"], meta["obs_rms_count"]
            targets: list[tuple[Any, str]] = (
                [(vec.obs_rms, "")] if keys is None else [(vec.obs_rms[k], f"_{i}") for i, k in enumerate(keys)]
            )
            if keys is not None and sorted(keys) != sorted(vec.obs_rms):
                raise ValueError(f"statistics for keys {keys}, the space normalizes {list(vec.obs_rms)}")
            for (rms, suffix), count in zip(targets, counts, strict=True):
                for name in ("mean", "var"):
                    value = np.asarray(body[f"obs_{name}{suffix}"], dtype=np.float64)
                    if value.shape != rms.mean.shape:
                        raise ValueError(f"obs_{name}{suffix} has shape {value.shape}, the space needs {rms.mean.shape}")
                    setattr(rms, name, value.copy())
                rms.count = float(count)
        vec.ret_rms.mean = np.float64(meta["ret_rms"]["mean"])
        vec.ret_rms.var = np.float64(meta["ret_rms"]["var"])
        vec.ret_rms.count = float(meta["ret_rms"]["count"])
    except CorruptFileError:
        raise
    except (KeyError, TypeError, ValueError, json.JSONDecodeError, AssertionError) as exc:
        raise CorruptFileError(f"{path} is not a VecNormalize statistics file ({type(exc).__name__}: {exc})") from exc
    return vec


def load_vec_normalize(path: str | os.PathLike[str], *, trusted: bool = False) -> Any:
    """Saved ``VecNormalize`` statistics, frozen (``training=False``, ``norm_reward=False``).

    An ``.npz`` (:func:`save_vec_normalize_npz`) loads without pickle and needs no trust; any
    other file is read as an SB3 ``VecNormalize`` pickle, which needs ``trusted=True``.

    Raises:
        UntrustedFileError: a pickle without ``trusted=True``.
        CorruptFileError: the file is unreadable or holds no ``VecNormalize``.
        FileNotFoundError: no such file.
    """
    path = Path(path)
    if path.suffix == ".npz":
        vec = read_vec_normalize_npz(path)
    else:
        require_trusted(path, "VecNormalize pickle", trusted)
        vec = _load_vec_normalize_pickle(path)
    vec.training, vec.norm_reward = False, False
    return vec


def _load_vec_normalize_pickle(path: Path) -> Any:
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    try:
        with open(path, "rb") as f:
            vec = pickle.load(f)
    except FileNotFoundError:
        raise
    except Exception as exc:  # a damaged pickle raises many types
        raise CorruptFileError(f"{path} is not a readable VecNormalize file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(vec, VecNormalize):
        raise CorruptFileError(f"{path} should hold an SB3 VecNormalize, got {type(vec).__name__}")
    return vec
