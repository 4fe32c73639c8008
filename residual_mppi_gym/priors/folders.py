"""Where a user's prior folder keeps its model and its ``VecNormalize`` statistics: found by name only.

:func:`find_prior_files` looks at file names and nothing else (no file is opened), so the trust
check can name every file that would be loaded before anything is read. The layouts it knows:

* **this package's** (``train-prior``): ``model.zip`` and ``manifest.json``, whose
  ``"vec_normalize"`` names the statistics (read by the caller: :func:`stated_statistics`);
* **SB3's recipe**: ``model.zip`` (or any ``X.zip``) with ``vecnormalize.pkl`` or
  ``vec_normalize.pkl`` (``VecNormalize.save``) beside it;
* **RL Zoo's training logs**: ``<algo>/<EnvId>_<n>/<EnvId>.zip`` (also ``best_model.zip`` and
  checkpoints there) with ``<algo>/<EnvId>_<n>/<EnvId>/vecnormalize.pkl``; the algorithm is the
  grandparent folder's name;
* **RL Zoo's Hub repos**: ``<algo>-<EnvId>.zip`` with ``vec_normalize.pkl`` beside it.

Statistics are never dropped silently: two candidate files raise (which one was meant is unclear).

Example:
    >>> import tempfile, pathlib
    >>> run = pathlib.Path(tempfile.mkdtemp()) / "ppo" / "Pendulum-v1_1"
    >>> (run / "Pendulum-v1").mkdir(parents=True)
    >>> for name in ("Pendulum-v1.zip", "best_model.zip", "Pendulum-v1/vecnormalize.pkl"):
    ...     (run / name).touch()
    >>> found = find_prior_files(run)
    >>> found.model.name, found.statistics.relative_to(run).as_posix(), found.algo
    ('Pendulum-v1.zip', 'Pendulum-v1/vecnormalize.pkl', 'PPO')
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from residual_mppi_gym.priors.algorithms import ALGOS

#: File names SB3 users and RL Zoo give ``VecNormalize`` statistics, and this package's ``.npz``.
STATISTICS_NAMES = ("vecnormalize.pkl", "vec_normalize.pkl", "vecnormalize.npz")
#: A folder name of RL Zoo's logs: ``<EnvId>_<n>``.
_ZOO_RUN = re.compile(r"^(?P<env>.+)_(?P<n>\d+)$")


@dataclass(frozen=True)
class PriorFiles:
    """What a prior folder holds, by name.

    Attributes:
        folder: The folder of the model zip.
        model: The SB3 model zip.
        manifest: ``manifest.json`` beside it, or ``None``.
        statistics: The ``VecNormalize`` statistics found by the layouts' names, or ``None``
            (a manifest may still name some: :func:`stated_statistics`).
        algo: The algorithm the layout names (RL Zoo's folder or zip name), upper case, or ``None``.
    """

    folder: Path
    model: Path
    manifest: Path | None
    statistics: Path | None
    algo: str | None


def _zoo_model(folder: Path) -> Path | None:
    """RL Zoo's logs: the ``X.zip`` with an ``X/`` folder beside it, if exactly one."""
    zips = sorted(p for p in folder.glob("*.zip") if (folder / p.stem).is_dir())
    return zips[0] if len(zips) == 1 else None


def _model_of(folder: Path) -> Path:
    if (folder / "model.zip").is_file():
        return folder / "model.zip"
    zoo = _zoo_model(folder)
    if zoo is not None:
        return zoo
    zips = sorted(folder.glob("*.zip"))
    if len(zips) == 1:
        return zips[0]
    raise FileNotFoundError(
        f"expected an SB3 model zip in {folder}: model.zip, RL Zoo's <EnvId>.zip beside an <EnvId>/ folder, or a "
        f"single .zip; got {[p.name for p in zips] or 'no zip'} (pass the zip's path itself)"
    )


def _algo_of(folder: Path, model: Path) -> str | None:
    if _ZOO_RUN.match(folder.name) and folder.parent.name.upper() in ALGOS:  # <algo>/<EnvId>_<n>/
        return folder.parent.name.upper()
    head, sep, _ = model.stem.partition("-")  # the Hub's <algo>-<EnvId>.zip
    return head.upper() if sep and head.upper() in ALGOS else None


def _statistics_of(folder: Path, model: Path) -> Path | None:
    places = [folder / model.stem]  # RL Zoo: <EnvId>.zip beside <EnvId>/
    run = _ZOO_RUN.match(folder.name)
    if run is not None:  # RL Zoo: best_model.zip, checkpoints beside <EnvId>/
        places.append(folder / run.group("env"))
    places.append(folder)
    found: list[Path] = []
    for place in places:
        for name in STATISTICS_NAMES:
            candidate = place / name
            if candidate.is_file() and candidate not in found:
                found.append(candidate)
    if len(found) > 1:
        raise ValueError(
            f"{model} has several VecNormalize statistics files beside it: {[os.fspath(p) for p in found]}; which "
            "ones it was trained under is unclear: keep one, or load the model and pass vec_normalize= yourself"
        )
    return found[0] if found else None


def find_prior_files(path: str | os.PathLike[str]) -> PriorFiles:
    """The model zip, manifest, statistics and algorithm of a prior folder or zip, by name.

    Args:
        path: A folder (of one of the module docstring's layouts) or the model zip itself.

    Raises:
        FileNotFoundError: no model zip where expected.
        ValueError: several candidate statistics files.
    """
    path = Path(path)
    if path.is_dir():
        folder, model = path, _model_of(path)
    elif path.is_file():
        folder, model = path.parent, path
    else:
        raise FileNotFoundError(f"expected a prior folder or an SB3 model zip at {os.fspath(path)!r}, got no such file")
    manifest = folder / "manifest.json"
    return PriorFiles(
        folder=folder,
        model=model,
        manifest=manifest if manifest.is_file() else None,
        statistics=_statistics_of(folder, model),
        algo=_algo_of(folder, model),
    )


def stated_statistics(files: PriorFiles, manifest: dict[str, Any] | None) -> Path | None:
    """The statistics a prior loads: those its manifest names (``"vec_normalize"``), else those found by name."""
    stated = manifest.get("vec_normalize") if manifest else None
    return files.folder / str(stated) if stated else files.statistics
