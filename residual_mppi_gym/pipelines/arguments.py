"""A prior named on a command line, for the pipelines' commands and the CLI's (:func:`load_prior_argument`).

``residual-mppi learn-dynamics``' own option types and checks are its command's
(:mod:`residual_mppi_gym.cli.learn_arguments`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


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
