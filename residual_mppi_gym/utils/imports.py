"""Objects named by import path in a file (``"module:qualname"``), imported only where that is safe.

A policy file names a parameter-free model class this way and a bundle its rewards. Importing
a module runs its code, so a path outside ``residual_mppi_gym`` needs the caller's ``trusted=True``.
"""

from __future__ import annotations

import importlib
from typing import Any

from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError

PACKAGE = __name__.partition(".")[0]  # "residual_mppi_gym"


def import_object(path: str, *, trusted: bool, what: str, source: str) -> Any:
    """The object at ``path`` (``"module:qualname"``).

    Args:
        path: ``"module:qualname"``.
        trusted: Allow a module outside ``residual_mppi_gym``.
        what: What it is, for messages (``"the dynamics class"``, ``"the reward"``).
        source: The file that names it, for messages.

    Raises:
        UntrustedFileError: ``path`` lies outside the package and ``trusted`` is not set (nothing imported).
        CorruptFileError: it cannot be imported.
    """
    module, _, qualname = path.partition(":")
    if not (module == PACKAGE or module.startswith(PACKAGE + ".")) and not trusted:
        raise UntrustedFileError(
            f"refusing to import {path!r} ({what}) that {source} names without trusted=True: importing a module "
            f"outside {PACKAGE} runs its code; pass trusted=True only for files you made or trust"
        )
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError, ValueError) as exc:
        raise CorruptFileError(f"{source}: {path!r} ({what}) cannot be imported ({exc})") from exc
    return obj
