"""A prior's files from a path: a shipped prior pickle-free and hash-checked, any other only when trusted.

A shipped prior's files are checked against its manifest's hashes (:func:`verify_files`) and load
with nothing unpickled (:func:`load_shipped_files`); a user path, a model zip or a folder in one of the
layouts of :mod:`~residual_mppi_gym.priors.folders`, loads with SB3's own loader and ``pickle``
(:func:`load_user_files`), so only with ``trusted=True``; untrusted, the refusal names the statistics
file the folder holds, if any.

The trust decision needs to know where the package's own priors sit: :data:`SHIPPED_PRIORS`,
the ``priors`` folder of :mod:`residual_mppi_gym.assets` (which passes its own folder in, so
that a test can point it elsewhere). This module imports nothing of the assets layer above it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.priors import sb3_files
from residual_mppi_gym.priors.algorithms import algo_class
from residual_mppi_gym.priors.folders import find_prior_files, stated_statistics
from residual_mppi_gym.priors.statistics_files import load_vec_normalize
from residual_mppi_gym.utils.integrity import verify_file
from residual_mppi_gym.utils.pipeline import read_manifest

#: Where the package's shipped priors are (``residual_mppi_gym/assets/priors``).
SHIPPED_PRIORS = Path(__file__).resolve().parents[1] / "assets" / "priors"


def shipped_name_of(path: str | os.PathLike[str], root: str | os.PathLike[str] = SHIPPED_PRIORS) -> str | None:
    """The shipped prior a path points at (its folder or its ``model.zip``) under ``root``, else ``None``."""
    try:
        target = Path(path).resolve()
        shipped = Path(root).resolve()
    except (OSError, RuntimeError):
        return None
    folder = target.parent if target.name == "model.zip" else target
    if folder.parent == shipped and (folder / "model.zip").exists():
        return folder.name
    return None


def load_shipped_files(folder: Path, name: str, device: str = "cpu") -> tuple[Any, Any | None]:
    """A shipped prior's model and statistics, hash-checked, with nothing unpickled.

    Args:
        folder: The prior's folder (``model.zip``, ``manifest.json``, statistics).
        name: Its name, for errors.
        device: Torch device.

    Raises:
        FileNotFoundError: the statistics its manifest names are missing.
        CorruptFileError: a file differs from its manifest's hash, the statistics are not an
            ``.npz``, or the manifest has no ``"sb3"`` section.
    """
    path = folder / "model.zip"
    manifest = read_manifest(folder / "manifest.json", f"shipped prior {name!r}'s manifest")
    stats_name = manifest.get("vec_normalize")
    stats = folder / stats_name if stats_name else None
    if stats is not None and not stats.exists():
        raise FileNotFoundError(f"prior {name!r} was trained on normalized observations: expected {stats}, got no such file")
    if stats is not None and stats.suffix != ".npz":
        raise CorruptFileError(f"shipped prior {name!r}: its statistics {stats.name} should be a pickle-free .npz")
    names = [path.name, *([stats.name] if stats is not None else [])]
    verify_files(folder, manifest, names, required=True, source=f"shipped prior {name!r}")
    if "sb3" not in manifest:
        raise CorruptFileError(f"shipped prior {name!r}: its manifest has no 'sb3' section to load model.zip without pickle")
    sha = manifest["files"][path.name]["sha256"]
    model = sb3_files.load_model_safely(path, algo_class(manifest["algo"]), manifest["sb3"], device=device, sha256=sha)
    return model, (load_vec_normalize(stats) if stats is not None else None)


def read_prior_folder(
    path: str | os.PathLike[str],
    *,
    algo: str | None = None,
    trusted: bool = False,
    device: str = "cpu",
    shipped: str | os.PathLike[str] = SHIPPED_PRIORS,
) -> tuple[Any, Any | None]:
    """The SB3 model and (or ``None``) the frozen ``VecNormalize`` of a prior at ``path``.

    A path into ``shipped`` loads as the shipped prior (safe, hash-checked,
    :func:`load_shipped_files`); any other needs ``trusted=True``
    (:func:`load_user_files`).

    Args:
        path: A prior folder or its ``model.zip``.
        algo: The algorithm of a path without a manifest naming it.
        trusted: Allow SB3's own (unpickling) loader for a path outside ``shipped``.
        device: Torch device.
        shipped: The folder of the shipped priors.

    Raises:
        UntrustedFileError: a user path without ``trusted=True``.
    """
    name = shipped_name_of(path, shipped)
    if name is not None:
        return load_shipped_files(Path(shipped) / name, name, device)
    model, vec, _ = load_user_files(path, algo, trusted=trusted, device=device)
    return model, vec


def verify_files(folder: Path, manifest: Mapping[str, Any], names: list[str], *, required: bool, source: str) -> None:
    """Check ``names`` in ``folder`` against the manifest's ``"files"`` hashes.

    Args:
        folder: Where the files are.
        manifest: The prior's manifest.
        names: The files about to be loaded.
        required: Every name must have a recorded hash (shipped priors); otherwise unrecorded
            files are not checked.
        source: What the manifest belongs to, for messages.

    Raises:
        CorruptFileError: a file's hash differs, or (``required``) is not recorded.
    """
    files = manifest.get("files") or {}
    for name in names:
        entry = files.get(name)
        if not isinstance(entry, Mapping) or not isinstance(entry.get("sha256"), str):
            if required:
                raise CorruptFileError(
                    f"{source}: its manifest records no SHA-256 for {name} (expected files[{name!r}]['sha256'])"
                )
            continue
        verify_file(folder / name, entry["sha256"], f"{source} file {name}")


def load_user_files(
    path: str | os.PathLike[str], algo: str | None = None, *, trusted: bool = False, device: str = "cpu"
) -> tuple[Any, Any | None, dict[str, Any] | None]:
    """A prior from a user path: a model zip, or a folder in one of the layouts of :mod:`~residual_mppi_gym.priors.folders`.

    The files load with SB3's own ``load`` (and ``pickle`` for a ``.pkl`` of statistics), so
    ``trusted=True`` is required. A folder's manifest names the algorithm (``"algo"``) and the
    statistics (``"vec_normalize"``); the hashes it records (``"files"``) are checked. Without a
    manifest naming them, SB3's and RL Zoo's ``vecnormalize.pkl`` / ``vec_normalize.pkl`` (beside
    the zip, or in RL Zoo's ``<EnvId>/`` folder beside it) are the statistics, and RL Zoo's
    folder names give the algorithm: statistics are never left behind.

    Args:
        path: The zip or the folder.
        algo: The algorithm (``"SAC"``, ``"PPO"``, ...); needed where neither a manifest nor
            RL Zoo's layout names it.
        trusted: The caller's statement that the files are theirs or trusted.
        device: Torch device.

    Returns:
        ``(model, vec_normalize or None, manifest or None)``.

    Raises:
        UntrustedFileError: without ``trusted=True`` (nothing is unpickled; the message names
            the statistics file the folder holds, if any).
        FileNotFoundError: no model where expected, or statistics the manifest names are missing.
        ValueError: no algorithm known, ``algo`` contradicts the manifest, or several candidate
            statistics files.
    """
    path = Path(path)
    if trusted is not True:
        _refuse_untrusted(path)
    files = find_prior_files(path)  # names only: nothing is opened
    manifest = read_manifest(files.manifest) if files.manifest is not None else None  # JSON: no code runs
    stats = stated_statistics(files, manifest)
    stated = manifest.get("algo") if manifest else None
    if algo is not None and stated is not None and str(algo).upper() != str(stated).upper():
        raise ValueError(f"{path}: algo={algo!r} was given, its manifest says {stated!r}")
    name = algo or stated or files.algo
    if name is None:
        raise ValueError(f"{path}: which SB3 algorithm saved it is unknown; pass algo= ('SAC', 'PPO', ...)")
    stats_name = manifest.get("vec_normalize") if manifest else None
    if manifest is not None:
        names = [files.model.name, *([str(stats_name)] if stats_name else [])]
        verify_files(files.folder, manifest, names, required=False, source=str(path))
    model = sb3_files.load_model_trusted(files.model, algo_class(str(name)), trusted=trusted, device=device)
    if stats is None:
        return model, None, manifest
    if not stats.exists():
        raise FileNotFoundError(f"{path} was trained on normalized observations: expected {stats}, got no such file")
    return model, load_vec_normalize(stats, trusted=trusted), manifest


def _refuse_untrusted(path: Path) -> None:
    """The :class:`UntrustedFileError` for a user prior path, naming the statistics file it holds, if any."""
    try:  # only names and the manifest's JSON are read, to say what would be loaded
        files = find_prior_files(path)
        stats = stated_statistics(files, read_manifest(files.manifest) if files.manifest is not None else None)
    except (OSError, ValueError, CorruptFileError):
        stats = None
    if stats is None:
        sb3_files.require_trusted(path, "prior", False)
        return
    held = "arrays" if stats.suffix == ".npz" else "a pickle"
    raise UntrustedFileError(
        f"refusing to load the prior {os.fspath(path)!r} without trusted=True: it holds the VecNormalize statistics "
        f"{os.fspath(stats)!r} ({held}) that its model {os.fspath(files.model)!r} was trained under, and would load them "
        f"with it: {sb3_files.TRUST_HINT}"
    )
