"""Command-line words to the objects the dynamics pipelines need.

A prior (:func:`load_prior_argument`), what a manifest records of it (:func:`prior_record`) and an add-on reward
(:func:`addon_argument`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


# -- files and the command line ----------------------------------------------------------------------
def load_prior_argument(prior: str, *, trusted: bool = False, algo: str | None = None) -> Any:
    """A prior named on a command line: a shipped prior's name, or (``trusted``) an SB3 ``model.zip`` / prior folder.

    A path into the shipped assets loads as the shipped prior (pickle-free, hash-checked); any
    other goes through SB3's own loader, which unpickles and can execute code: it needs
    ``trusted=True`` (:func:`residual_mppi_gym.assets.load_prior`).

    Raises:
        UntrustedFileError: a path outside the shipped assets without ``trusted=True``.
        FileNotFoundError: neither a shipped name nor an existing path.
    """
    from residual_mppi_gym import assets

    if prior in assets.available_priors():
        return assets.load_prior(prior)
    if not Path(prior).exists():
        raise FileNotFoundError(
            f"--prior {prior!r} is neither a shipped prior ({assets.available_priors()}) nor an existing path"
        )
    return assets.load_prior(path=prior, trusted=trusted, algo=algo)


def prior_record(prior: str) -> dict[str, Any]:
    """What a manifest records of a prior named on a command line: its name or path and its ``model.zip``'s SHA-256."""
    from residual_mppi_gym import assets
    from residual_mppi_gym.utils.integrity import sha256_file

    name = prior if prior in assets.available_priors() else assets.shipped_prior_name(prior)
    if name is not None:
        return {"name": name, "sha256": sha256_file(assets.prior_path(name))}
    path = Path(prior)
    zip_file = path / "model.zip" if path.is_dir() else path
    return {"path": str(path), "sha256": sha256_file(zip_file)}


def addon_argument(text: str, *, trusted: bool = False) -> Any:
    """An add-on named on a command line: a task preset's name (its add-on) or ``MODULE:NAME`` of a reward function.

    A ``MODULE:NAME`` the package registers as a reward (:func:`residual_mppi_gym.trust.registered_names`) loads
    as it is; any other is imported only with ``trusted`` (``--trusted``: importing a module runs its code), as
    ``residual-mppi tune`` does.

    Raises:
        ValueError: neither names one, or it cannot be imported.
        UntrustedFileError: an unregistered ``MODULE:NAME`` without ``trusted``.
    """
    from residual_mppi_gym.errors import CorruptFileError
    from residual_mppi_gym.tasks import TASKS
    from residual_mppi_gym.trust import import_object
    from residual_mppi_gym.utils.registry import REWARD

    if text in TASKS:
        return TASKS[text].addon_reward
    module, sep, name = text.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"--addon must be a task preset ({sorted(TASKS)}) or MODULE:NAME of a reward function, got {text!r}")
    try:
        reward = import_object(text, trusted=trusted, purpose=REWARD, source="--addon")
    except CorruptFileError as exc:
        raise ValueError(f"--addon {text!r}: cannot import it ({exc})") from None
    if not callable(reward):
        raise ValueError(f"--addon {text!r} is a {type(reward).__name__}, not a reward function r_R(obs, action, next_obs)")
    return reward
