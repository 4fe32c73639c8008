"""Shipped model files (priors, dynamics) with their manifests; loading needs no network.

A prior trained on normalized observations (``--normalize``, see
:mod:`residual_mppi_gym.pipelines.train_prior`) ships its SB3 ``VecNormalize`` statistics as
``vecnormalize.npz`` beside ``model.zip`` (named by the manifest's ``"vec_normalize"``).
:func:`load_prior` then returns a :class:`NormalizedSB3Model`: a
:class:`~residual_mppi_gym.priors.SB3Prior` (batched torch, normalizing) that also has the SB3
model's ``predict`` and ``set_random_seed``, normalizing there too, so every caller — the
planner, the ``prior`` baseline, collectors — feeds the networks what they were trained on.

**Trust.** A shipped prior loads with nothing unpickled
(:mod:`residual_mppi_gym.priors.sb3_files`: the zip's pickled ``data`` entries are rebuilt from
the manifest's plain ``"sb3"`` section, the statistics are arrays) after its files' SHA-256s are
checked against the manifest's ``"files"``. A prior from any other path goes through SB3's own
loader, which unpickles (can execute code): ``load_prior(path=..., trusted=True)``, only for
files you made or trust; without ``trusted=True`` it raises
:class:`~residual_mppi_gym.errors.UntrustedFileError`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from residual_mppi_gym.priors import loading
from residual_mppi_gym.priors.sb3 import SB3Prior
from residual_mppi_gym.priors.statistics_files import load_vec_normalize as load_vec_normalize  # re-exported: statistics by path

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
        source: Where the statistics came from, for ``repr`` (``statistics_source``).

    Attributes:
        vec_normalize: The statistics.
    """

    def __init__(self, model: Any, vec_normalize: Any, *, source: str | None = None) -> None:
        if not getattr(vec_normalize, "norm_obs", False):
            raise ValueError(f"expected a VecNormalize that normalizes observations, got norm_obs={vec_normalize.norm_obs!r}")
        vec_normalize.training = False
        self.vec_normalize = vec_normalize
        super().__init__(model, vec_normalize=vec_normalize)
        self.statistics_source = source if source is not None else "the VecNormalize it was loaded with"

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
        return (
            f"NormalizedSB3Model({type(self.model).__name__}, observations normalized by the VecNormalize statistics of "
            f"{self.statistics_source}, clip_obs={self.vec_normalize.clip_obs})"
        )


def available_priors() -> list[str]:
    """Names of the shipped priors."""
    return sorted(p.name for p in (ASSETS / "priors").iterdir() if (p / "model.zip").exists())


def _check_name(name: Any) -> str:
    """``name`` if it can name a shipped prior; a path raises :class:`UntrustedFileError` (use ``path=``)."""
    from residual_mppi_gym.errors import UntrustedFileError

    text = os.fspath(name) if isinstance(name, (str, os.PathLike)) else None
    if not isinstance(name, str) or not text or text in (".", "..") or any(sep in text for sep in ("/", "\\", os.sep)):
        raise UntrustedFileError(
            f"{text if text is not None else name!r} is not the name of a shipped prior ({available_priors()}); to load "
            "a prior from a path, call load_prior(path=..., trusted=True): its SB3 model zip (pickled 'data' entries) "
            "and a VecNormalize pickle can execute code when loaded, so pass trusted=True only for files you made or trust"
        )
    return name


def shipped_prior_name(path: str | os.PathLike) -> str | None:
    """The shipped prior a path points at (its folder or its ``model.zip``), else ``None``."""
    return loading.shipped_name_of(path, ASSETS / "priors")


def prior_path(name: str) -> Path:
    """Path of a shipped prior's ``model.zip``.

    Raises:
        FileNotFoundError: with the list of shipped priors, if ``name`` is not one.
        UntrustedFileError: ``name`` is a path (load those with ``load_prior(path=..., trusted=True)``).
    """
    path = ASSETS / "priors" / _check_name(name) / "model.zip"
    if not path.exists():
        raise FileNotFoundError(f"no shipped prior called {name!r}; shipped: {available_priors()}")
    return path


def prior_manifest(name: str) -> dict[str, Any]:
    """The manifest (how it was trained, its evaluation return, its files' hashes) of a shipped prior."""
    from residual_mppi_gym.utils.pipeline import read_manifest

    return read_manifest(prior_path(name).parent / "manifest.json", f"shipped prior {name!r}'s manifest")


def prior_files(name: str) -> list[Path]:
    """The files a shipped prior loads from: ``model.zip`` and, if it has one, its ``VecNormalize`` statistics."""
    path = prior_path(name)
    stats = prior_manifest(name).get("vec_normalize")
    return [path, path.parent / stats] if stats else [path]


def _load_shipped(name: str, device: str) -> tuple[Any, Any | None]:
    """A shipped prior's model and statistics, hash-checked, with nothing unpickled."""
    return loading.load_shipped_files(prior_path(name).parent, name, device)


def load_prior_files(
    path: str | os.PathLike, *, algo: str | None = None, trusted: bool = False, device: str = "cpu"
) -> tuple[Any, Any | None]:
    """The SB3 model and (or ``None``) the frozen ``VecNormalize`` of a prior at ``path``.

    A path into the shipped assets loads as the shipped prior (safe, hash-checked); any other
    needs ``trusted=True`` (:func:`residual_mppi_gym.priors.loading.read_prior_folder`).

    Raises:
        UntrustedFileError: a user path without ``trusted=True``.
    """
    return loading.read_prior_folder(path, algo=algo, trusted=trusted, device=device, shipped=ASSETS / "priors")


def load_prior(
    name: str | None = None,
    device: str = "cpu",
    *,
    path: str | os.PathLike | None = None,
    trusted: bool = False,
    algo: str | None = None,
) -> Any:
    """Load a shipped prior by name, or (``trusted=True``) a prior from a path.

    A shipped prior (``load_prior("halfcheetah_sac")``) loads with nothing unpickled, after its
    files' SHA-256s are checked against its manifest. ``load_prior(path=..., trusted=True)``
    loads a folder with ``model.zip`` (and ``manifest.json``: ``"algo"``, ``"vec_normalize"``,
    ``"files"`` hashes), or a bare ``model.zip`` with ``algo=``, through SB3's own loader, which
    unpickles the zip's serialized entries: only for files you made or trust. SB3's and RL Zoo's
    own folders load too, their ``VecNormalize`` pickle with them: ``vecnormalize.pkl`` (or
    ``vec_normalize.pkl``) beside the zip, RL Zoo's ``<algo>/<EnvId>_1/<EnvId>.zip`` with
    ``<EnvId>_1/<EnvId>/vecnormalize.pkl`` (the algorithm read from the folder's name)
    (:mod:`residual_mppi_gym.priors.folders`). Without ``trusted=True`` such a folder is refused,
    and the message names its statistics file.

    Args:
        name: A shipped prior (:func:`available_priors`).
        device: Torch device.
        path: A prior folder or ``model.zip`` instead of a name.
        trusted: Allow loading ``path`` with code-executing loaders (SB3's zip loader, pickle).
        algo: The algorithm of a ``path`` without a manifest naming it.

    Returns:
        The SB3 model, or for a prior trained on normalized observations a
        :class:`NormalizedSB3Model` (``predict`` and the batched torch methods normalize).

    Raises:
        FileNotFoundError: if the prior, or the statistics its manifest names, are missing.
        UntrustedFileError: ``path`` (or a path given as ``name``) without ``trusted=True``.
        CorruptFileError: a file differs from its manifest's hash, or cannot be rebuilt.
        ValueError: a folder with several candidate statistics files, or no algorithm known.
    """
    if (name is None) == (path is None):
        raise TypeError(f"load_prior: give a shipped prior's name or path=, exactly one; got name={name!r}, path={path!r}")
    if path is not None:
        model, vec = load_prior_files(path, algo=algo, trusted=trusted, device=device)
        source = f"the files of {os.fspath(path)!r}"
    else:
        model, vec = _load_shipped(_check_name(name), device)
        source = f"the shipped prior {name!r}"
    if vec is None or not vec.norm_obs:  # statistics that normalize no observation change nothing
        return model
    return NormalizedSB3Model(model, vec, source=source)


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
    or, for the racetrack, :class:`~residual_mppi_gym.racing.split.SplitStateDynamics`.

    The file's SHA-256 is checked against the one its ``manifest.json`` records under
    ``"files": {"model.pt": {"sha256": ...}}`` (when it records one), and its content against
    the checksum it carries.

    Raises:
        FileNotFoundError: with the list of shipped models, if ``name`` is not one.
        CorruptFileError: the file is unreadable, of an unknown format, or differs from what its
            manifest records (altered or damaged); the manifest is unreadable.
    """
    from residual_mppi_gym.errors import CorruptFileError
    from residual_mppi_gym.trust import load_model_file
    from residual_mppi_gym.utils.integrity import verify_file
    from residual_mppi_gym.utils.pipeline import read_manifest

    path = dynamics_path(name)
    manifest_path = path.parent / "manifest.json"
    if manifest_path.exists():  # without one, the model file's own checksum is what is checked
        manifest = read_manifest(manifest_path, f"shipped dynamics model {name!r}'s manifest")
        files = manifest.get("files")
        entry = files.get(path.name) if isinstance(files, dict) else None
        expected = entry.get("sha256") if isinstance(entry, dict) else None
        if not isinstance(expected, str):
            raise CorruptFileError(
                f"{manifest_path}: records no SHA-256 for {path.name} (expected files[{path.name!r}]['sha256'])"
            )
        verify_file(path, expected, f"shipped dynamics model {name!r}")
    return load_model_file(path, env=env, map_location=device)
