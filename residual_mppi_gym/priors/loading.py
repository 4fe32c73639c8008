"""A prior's files from a path: a shipped prior pickle-free and hash-checked, any other only when trusted.

The trust decision needs to know where the package's own priors sit: :data:`SHIPPED_PRIORS`,
the ``priors`` folder of :mod:`residual_mppi_gym.assets` (which passes its own folder in, so
that a test can point it elsewhere). This module imports nothing of the assets layer above it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.priors import sb3_files
from residual_mppi_gym.priors.algorithms import algo_class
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
    sb3_files.verify_files(folder, manifest, names, required=True, source=f"shipped prior {name!r}")
    if "sb3" not in manifest:
        raise CorruptFileError(f"shipped prior {name!r}: its manifest has no 'sb3' section to load model.zip without pickle")
    sha = manifest["files"][path.name]["sha256"]
    model = sb3_files.load_model_safely(path, algo_class(manifest["algo"]), manifest["sb3"], device=device, sha256=sha)
    return model, (sb3_files.load_vec_normalize(stats) if stats is not None else None)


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
    (:func:`residual_mppi_gym.priors.sb3_files.load_user_files`).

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
    model, vec, _ = sb3_files.load_user_files(path, algo, trusted=trusted, device=device)
    return model, vec
