"""``residual-mppi learn-dynamics``' command-line words to the objects the command needs.

What a manifest records of a prior (:func:`prior_record`), an add-on reward (:func:`addon_argument`), and the
command's own option types and checks (:func:`held_out_argument`, :func:`noise_argument`,
:func:`make_env_argument`, :func:`check_steps_memory`). A prior itself is read by
:func:`residual_mppi_gym.pipelines.arguments.load_prior_argument`, which the pipelines' own commands share.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import gymnasium as gym

from residual_mppi_gym.pipelines.collection import PRIOR_NOISE
from residual_mppi_gym.utils.cli_args import registered_env_spec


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


#: ``--steps`` at most.
MAX_STEPS = 10**9


def held_out_argument(text: str) -> float | int:
    """The argparse type of ``--held-out``: a share ``0 < x < 1`` (a float) or a number of transitions (an int)."""
    expected = f"expected a share (0 < x < 1) or a number of transitions (1..{MAX_STEPS}), got {text!r}"
    try:
        count = int(text)
    except ValueError:
        try:
            share = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(expected) from None
        if not 0.0 < share < 1.0:
            raise argparse.ArgumentTypeError(expected) from None
        return share
    if not 1 <= count <= MAX_STEPS:
        raise argparse.ArgumentTypeError(expected)
    return count


def noise_argument(text: str) -> str | float:
    """The argparse type of ``--noise``: ``"prior"`` or a finite std ``σ >= 0`` (kept as its text)."""
    if text == PRIOR_NOISE:
        return text
    try:
        std = float(text)
    except ValueError:
        std = math.nan
    if not (math.isfinite(std) and std >= 0):
        raise argparse.ArgumentTypeError(f"expected {PRIOR_NOISE!r} or a finite std σ >= 0, got {text!r}")
    return text


def make_env_argument(env_id: str, env_kwargs: dict[str, Any], limit: dict[str, Any]) -> gym.Env:
    """``gym.make(env_id, **env_kwargs)``, its failures naming ``--env-id`` or ``--env-kwargs``."""
    try:
        registered_env_spec(env_id)
    except ImportError as exc:
        raise ValueError(f"--env-id: expected an importable module in {env_id!r}, got {exc}") from None
    except gym.error.Error as exc:
        raise ValueError(f"--env-id: expected a registered Gymnasium id, got {env_id!r} ({exc})") from None
    try:
        return gym.make(env_id, **env_kwargs, **limit)
    except (TypeError, ValueError, gym.error.Error) as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ValueError(
            f"--env-kwargs: expected gym.make keywords {env_id} accepts, got {env_kwargs!r} ({type(exc).__name__}: {first})"
        ) from None


def check_steps_memory(env: gym.Env, steps: int) -> None:
    """Refuse a ``--steps`` whose transitions (observation, action, next observation) cannot fit in memory."""
    from residual_mppi_gym.utils.cli_args import available_memory

    per = 4 * (2 * gym.spaces.flatdim(env.observation_space) + gym.spaces.flatdim(env.action_space) + 4)
    need, have = 2 * steps * per, available_memory()  # the dataset and its training copies
    if have is not None and need > have / 2:
        raise ValueError(
            f"--steps: expected transitions that fit in memory, got {steps}: about {need / 2**30:.3g} GiB "
            f"({per} bytes each, twice), over half of the {have / 2**30:.3g} GiB available — lower --steps"
        )
