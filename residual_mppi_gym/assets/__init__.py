"""Shipped model files (priors, dynamics) with their manifests; loading needs no network.

A prior trained on normalized observations (``--normalize``, see
:mod:`residual_mppi_gym.priors.training`) ships its SB3 ``VecNormalize`` statistics as
``vecnormalize.pkl`` beside ``model.zip`` (named by the manifest's ``"vec_normalize"``).
:func:`load_prior` then returns a :class:`NormalizedSB3Model`: a
:class:`~residual_mppi_gym.priors.SB3Prior` (batched torch, normalizing) that also has the SB3
model's ``predict`` and ``set_random_seed``, normalizing there too, so every caller — the
planner, the ``prior`` baseline, collectors — feeds the networks what they were trained on.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.priors.sb3 import SB3Prior

ASSETS = Path(__file__).resolve().parent


class NormalizedSB3Model(SB3Prior):
    """An SB3 model trained on ``VecNormalize``-d observations, usable wherever a loaded prior is.

    As a :class:`~residual_mppi_gym.priors.SB3Prior` its batched ``mode``/``log_prob`` normalize
    ``(N, n)`` raw observations first; :meth:`predict` normalizes raw numpy observations before
    the SB3 model's own ``predict``. Other attributes (``policy``, ``save``, ...) are the model's.

    Args:
        model: The SB3 model.
        vec_normalize: Its frozen ``VecNormalize`` (``training=False``); only the observation
            statistics and ``clip_obs`` are used.

    Attributes:
        vec_normalize: The statistics.
    """

    def __init__(self, model: Any, vec_normalize: Any) -> None:
        if not getattr(vec_normalize, "norm_obs", False):
            raise ValueError(f"expected a VecNormalize that normalizes observations, got norm_obs={vec_normalize.norm_obs!r}")
        vec_normalize.training = False
        self.vec_normalize = vec_normalize
        super().__init__(model, vec_normalize=vec_normalize)

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` on normalized observations: ``(n,)`` or ``(B, n)`` raw -> ``(m,)`` or ``(B, m)``."""
        seen = self.vec_normalize.normalize_obs(np.asarray(observation, dtype=np.float32)).astype(np.float32)
        return self.model.predict(seen, state, episode_start, deterministic)

    def set_random_seed(self, seed: int | None = None) -> None:
        """The SB3 model's ``set_random_seed`` (the sampling of ``predict(deterministic=False)``)."""
        self.model.set_random_seed(seed)

    def __getattr__(self, name: str) -> Any:
        if name in ("model", "vec_normalize") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.model, name)

    def __repr__(self) -> str:
        return f"NormalizedSB3Model({type(self.model).__name__}, clip_obs={self.vec_normalize.clip_obs})"


def load_vec_normalize(path: str | Path) -> Any:
    """A saved SB3 ``VecNormalize`` without an env (its statistics), frozen: ``training=False``.

    Raises:
        CorruptFileError: the file is unreadable or holds no ``VecNormalize``.
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from residual_mppi_gym.errors import CorruptFileError

    try:
        with open(path, "rb") as f:
            vec = pickle.load(f)
    except FileNotFoundError:
        raise
    except Exception as exc:  # a damaged pickle raises many types
        raise CorruptFileError(f"{path} is not a readable VecNormalize file ({type(exc).__name__}: {exc})") from exc
    if not isinstance(vec, VecNormalize):
        raise CorruptFileError(f"{path} should hold an SB3 VecNormalize, got {type(vec).__name__}")
    vec.training, vec.norm_reward = False, False
    return vec


def available_priors() -> list[str]:
    """Names of the shipped priors."""
    return sorted(p.name for p in (ASSETS / "priors").iterdir() if (p / "model.zip").exists())


def prior_path(name: str) -> Path:
    """Path of a shipped prior's ``model.zip``.

    Raises:
        FileNotFoundError: with the list of shipped priors, if ``name`` is not one.
    """
    path = ASSETS / "priors" / name / "model.zip"
    if not path.exists():
        raise FileNotFoundError(f"no shipped prior called {name!r}; shipped: {available_priors()}")
    return path


def prior_manifest(name: str) -> dict[str, Any]:
    """The manifest (how it was trained, its evaluation return) of a shipped prior."""
    return json.loads((prior_path(name).parent / "manifest.json").read_text())


def prior_files(name: str) -> list[Path]:
    """The files a shipped prior loads from: ``model.zip`` and, if it has one, its ``VecNormalize`` statistics."""
    path = prior_path(name)
    stats = prior_manifest(name).get("vec_normalize")
    return [path, path.parent / stats] if stats else [path]


def load_prior(name: str, device: str = "cpu") -> Any:
    """Load a shipped prior (the algorithm is read from its manifest).

    Returns:
        The SB3 model, or for a prior trained on normalized observations a
        :class:`NormalizedSB3Model` (``predict`` and the batched torch methods normalize).

    Raises:
        FileNotFoundError: if the prior, or the statistics its manifest names, are missing.
    """
    from residual_mppi_gym.priors.training import algo_class

    manifest = prior_manifest(name)
    model = algo_class(manifest["algo"]).load(prior_path(name), device=device)
    if not manifest.get("vec_normalize"):
        return model
    stats = prior_path(name).parent / manifest["vec_normalize"]
    if not stats.exists():
        raise FileNotFoundError(f"prior {name!r} was trained on normalized observations: expected {stats}, got no such file")
    return NormalizedSB3Model(model, load_vec_normalize(stats))


def dynamics_path(name: str) -> Path:
    """Path of a shipped dynamics model's ``model.pt`` (load it with ``MLPDynamics.load``)."""
    path = ASSETS / "dynamics" / name / "model.pt"
    if not path.exists():
        shipped = sorted(p.name for p in (ASSETS / "dynamics").iterdir() if (p / "model.pt").exists())
        raise FileNotFoundError(f"no shipped dynamics model called {name!r}; shipped: {shipped}")
    return path


def load_dynamics(name: str, env: Any | None = None, device: str = "cpu") -> Any:
    """Load a shipped dynamics model; with ``env``, check it was made for the env's spaces.

    The class is read from the file's format: :class:`~residual_mppi_gym.dynamics.MLPDynamics`
    or, for the racetrack, :class:`~residual_mppi_gym.dynamics.split.SplitStateDynamics`.

    Raises:
        FileNotFoundError: with the list of shipped models, if ``name`` is not one.
        CorruptFileError: the file is unreadable or of an unknown format.
    """
    from residual_mppi_gym.utils.torch_files import load_payload

    path = dynamics_path(name)
    fmt = load_payload(path, "dynamics model").get("format", "")
    if str(fmt).startswith("residual_mppi_gym.SplitStateDynamics/"):
        from residual_mppi_gym.dynamics.split import SplitStateDynamics

        return SplitStateDynamics.load(path, env=env, map_location=device)
    from residual_mppi_gym.dynamics.mlp import MLPDynamics

    return MLPDynamics.load(path, env=env, map_location=device)
