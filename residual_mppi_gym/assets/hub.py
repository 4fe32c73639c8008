"""Priors from Hugging Face Hub repos in RL Zoo's layout (``huggingface_sb3``), read from a local folder.

RL Zoo (and ``huggingface_sb3.package_to_hub``) publishes an agent as a repo ``<org>/<algo>-<EnvId>``
holding ``<algo>-<EnvId>.zip`` (the SB3 model), ``env_kwargs.yml``, ``config.yml``, and
``vec_normalize.pkl`` when it was trained on normalized observations. The Hub delivers a repo into
its cache as ``<cache>/models--<org>--<name>/snapshots/<revision>/``, with
``refs/main`` naming the revision. :func:`load_zoo_prior` takes such a folder, a repo id found in the
cache, or (with ``huggingface_hub`` installed and a network) downloads the repo first.

**Trust.** An RL Zoo zip pickles parts of the model (SB3's own format: its ``data`` entries
carry cloudpickle) and ``vec_normalize.pkl`` is a pickle: loading either runs code from the
repo, so ``trusted=True`` is required, as for any prior outside the shipped ones (README,
*Security*). ``env_kwargs.yml`` is read with YAML's safe loader; ``config.yml`` (which RL Zoo
writes with Python-object tags) is not read. The ``hub`` extra brings PyYAML; downloading needs
``huggingface_hub`` besides (not a dependency: a folder, or a repo already in the cache, loads
without it).
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from residual_mppi_gym.assets import NormalizedSB3Model
from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.priors.algorithms import algo_class
from residual_mppi_gym.priors.sb3_files import load_model_trusted, require_trusted
from residual_mppi_gym.priors.statistics_files import load_vec_normalize

#: Files of an RL Zoo repo that are not the model.
_NOT_THE_MODEL = {"train_eval_metrics.zip"}


@dataclass(frozen=True)
class ZooFiles:
    """What an RL Zoo folder holds.

    Attributes:
        folder: The folder.
        model: ``<algo>-<EnvId>.zip``.
        algo: The SB3 algorithm, upper case (``"SAC"``), from the zip's name.
        env_id: The env id, from the zip's name.
        env_kwargs: ``env_kwargs.yml`` (``{}`` without one).
        vec_normalize: ``vec_normalize.pkl``, or ``None``.
    """

    folder: Path
    model: Path
    algo: str
    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    vec_normalize: Path | None = None


def zoo_files(folder: str | os.PathLike[str]) -> ZooFiles:
    """Find the model, algorithm, env and statistics of an RL Zoo folder.

    Raises:
        FileNotFoundError: no folder, or no ``<algo>-<EnvId>.zip`` in it.
        CorruptFileError: several candidate zips, a name that is not ``<algo>-<EnvId>``, or an
            ``env_kwargs.yml`` that is not a YAML mapping.
    """
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"expected an RL Zoo folder at {root}, got no such folder")
    zips = sorted(p for p in root.glob("*.zip") if p.name not in _NOT_THE_MODEL)
    if not zips:
        raise FileNotFoundError(f"{root} holds no <algo>-<EnvId>.zip (RL Zoo's layout)")
    if len(zips) > 1:
        raise CorruptFileError(f"{root} holds several model zips {[p.name for p in zips]}: which one is the agent is unclear")
    algo, sep, env_id = zips[0].stem.partition("-")
    if not sep or not env_id:
        raise CorruptFileError(f"{zips[0].name}: expected RL Zoo's '<algo>-<EnvId>.zip' name")
    try:
        algo_class(algo.upper())
    except (KeyError, ValueError) as exc:
        raise CorruptFileError(f"{zips[0].name}: {algo!r} is not an SB3 algorithm the package knows ({exc})") from exc
    env_kwargs: dict[str, Any] = {}
    kwargs_file = root / "env_kwargs.yml"
    if kwargs_file.is_file():
        try:
            yaml: Any = importlib.import_module("yaml")  # PyYAML; no type information
        except ImportError as exc:
            raise ImportError("reading env_kwargs.yml needs PyYAML: pip install 'residual-mppi-gym[hub]'") from exc

        try:
            loaded = yaml.safe_load(kwargs_file.read_text()) or {}
        except yaml.YAMLError as exc:
            raise CorruptFileError(f"{kwargs_file}: not plain YAML ({exc})") from exc
        if not isinstance(loaded, dict):
            raise CorruptFileError(f"{kwargs_file}: expected a mapping of gym.make keywords, got {type(loaded).__name__}")
        env_kwargs = loaded
    stats = root / "vec_normalize.pkl"
    return ZooFiles(root, zips[0], algo.upper(), env_id, env_kwargs, stats if stats.is_file() else None)


def hub_cache() -> Path:
    """The Hub's cache folder: ``HF_HUB_CACHE``, else ``HF_HOME/hub``, else ``~/.cache/huggingface/hub``."""
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"])
    home = Path(os.environ.get("HF_HOME", Path.home() / ".cache" / "huggingface"))
    return home / "hub"


def snapshot_folder(repo_id: str, cache_dir: str | os.PathLike[str] | None = None, revision: str = "main") -> Path:
    """The local folder of ``repo_id`` (``"<org>/<name>"``) in the Hub's cache; downloads it if absent.

    Raises:
        ValueError: ``repo_id`` is not ``"<org>/<name>"``.
        FileNotFoundError: not in the cache, and ``huggingface_hub`` is not installed or cannot download it.
    """
    org, sep, name = repo_id.partition("/")
    if not sep or not org or not name or "/" in name:
        raise ValueError(f"expected a Hub repo id '<org>/<name>' (e.g. 'sb3/sac-Pendulum-v1'), got {repo_id!r}")
    cache = Path(cache_dir) if cache_dir is not None else hub_cache()
    repo = cache / f"models--{org}--{name}"
    ref = repo / "refs" / revision
    snapshot = repo / "snapshots" / (ref.read_text().strip() if ref.is_file() else revision)
    if snapshot.is_dir():
        return snapshot
    try:
        from huggingface_hub import snapshot_download  # type: ignore[import-not-found, unused-ignore]
    except ImportError as exc:
        raise FileNotFoundError(
            f"{repo_id} is not in the Hub cache {cache}, and downloading it needs huggingface_hub (pip install huggingface_hub)"
        ) from exc
    try:
        return Path(snapshot_download(repo_id, revision=revision, cache_dir=cache))
    except Exception as exc:  # network or Hub errors of many types
        raise FileNotFoundError(f"{repo_id} is not in the Hub cache {cache} and could not be downloaded ({exc})") from exc


def load_zoo_prior(
    source: str | os.PathLike[str],
    *,
    trusted: bool = False,
    device: str = "cpu",
    cache_dir: str | os.PathLike[str] | None = None,
) -> Any:
    """An RL Zoo agent as a prior: from a folder in its layout, or a Hub repo id.

    Example (not run: it needs the repo)::

        prior = load_zoo_prior("sb3/sac-Pendulum-v1", trusted=True)

    Args:
        source: An RL Zoo folder, or a Hub repo id ``"<org>/<algo>-<EnvId>"`` (found in the cache,
            else downloaded with ``huggingface_hub``).
        trusted: Required: the zip and ``vec_normalize.pkl`` unpickle (see the module's *Trust*).
        device: Torch device.
        cache_dir: The Hub cache (default: Hugging Face's).

    Returns:
        The SB3 model, or a :class:`~residual_mppi_gym.assets.NormalizedSB3Model` for an agent
        trained on normalized observations; ``model.zoo`` holds its :class:`ZooFiles`.

    Raises:
        UntrustedFileError: without ``trusted=True`` (nothing is read).
        FileNotFoundError: no such folder or repo.
        CorruptFileError: not RL Zoo's layout.
    """
    path = Path(source)
    folder = path if path.exists() else snapshot_folder(str(source), cache_dir)
    require_trusted(folder, "RL Zoo agent (its zip and vec_normalize.pkl unpickle)", trusted)
    files = zoo_files(folder)
    model = load_model_trusted(files.model, algo_class(files.algo), trusted=trusted, device=device)
    if files.vec_normalize is not None:
        model = NormalizedSB3Model(model, load_vec_normalize(files.vec_normalize, trusted=trusted))
    model.zoo = files
    return model
