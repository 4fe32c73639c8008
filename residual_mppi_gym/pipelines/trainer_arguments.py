"""The command line every prior trainer shares (``train_prior``, ``train_rl_baseline``): trust, refill, bounds, checks."""

from __future__ import annotations

import argparse
import inspect

import gymnasium as gym

from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig
from residual_mppi_gym.pipelines.replay_refill import DEFAULT_REFILL_STEPS
from residual_mppi_gym.priors.algorithms import algo_class
from residual_mppi_gym.utils import cli_args


def add_resume_trust_argument(parser: argparse.ArgumentParser) -> None:
    """``--trusted``: resume from checkpoints the trainer's record does not list (every trainer's command line)."""
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="resume from any checkpoint in OUT/checkpoints, also those the trainer's record does not list (SB3 checkpoints "
        "and pickled replay buffers can execute code: only for folders you made)",
    )


def add_refill_argument(parser: argparse.ArgumentParser) -> None:
    """``--refill-steps``: what a resume collects first when a checkpoint's replay buffer is gone."""
    parser.add_argument(
        "--refill-steps",
        type=int,
        default=DEFAULT_REFILL_STEPS,
        help="resuming an off-policy checkpoint without its replay buffer: env steps collected with its policy, "
        f"without updates, before training goes on (default {DEFAULT_REFILL_STEPS})",
    )


def harden_training_arguments(parser: argparse.ArgumentParser) -> None:
    """Bounded types for the numeric options of a trainer's command line (every trainer's)."""
    from residual_mppi_gym.utils.cli_args import harden, integer, non_negative, real, seed, threads

    steps = integer(1, 10**10, why="environment steps")
    types = {
        "total_steps": steps,
        "seed": seed,
        "checkpoint_every": steps,
        "eval_episodes": integer(1, 100_000),
        "n_envs": integer(1, 1024, why="environments in this process"),
        "torch_threads": threads,
        "critic_warmup": integer(0, 10**10, why="environment steps"),
        "flip_up_z": real(-1.0, 1.0, low_open=True, high_open=True, why="the z of a unit axis"),
        "tilt_penalty": non_negative,
        "refill_steps": integer(0, 10**10, why="environment steps"),
    }
    dests = {action.dest for action in parser._actions}
    harden(parser, {k: v for k, v in types.items() if k in dests})


def check_training_arguments(parser: argparse.ArgumentParser, config: PriorTrainingConfig, env_flag: str) -> None:
    """Build the env once (``--env-id``, ``--env-kwargs``) and check ``--algo-kwargs`` names; ``parser.error`` if not."""
    try:
        cli_args.registered_env_spec(config.env_id)
    except ImportError as exc:
        parser.error(f"argument {env_flag}: expected an importable module in {config.env_id!r}, got {exc}")
    except gym.error.Error as exc:
        parser.error(f"argument {env_flag}: expected a registered Gymnasium id, got {config.env_id!r} ({exc})")
    try:
        env = gym.make(config.env_id, **config.env_kwargs)
    except (TypeError, ValueError, gym.error.Error) as exc:
        parser.error(f"argument --env-kwargs: expected gym.make keywords {config.env_id} accepts, got {config.env_kwargs!r} "
                     f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})")  # fmt: skip
    env.close()
    cls = algo_class(config.algo)
    parameters = inspect.signature(cls.__init__).parameters
    if not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        unknown = sorted(set(config.algo_kwargs) - set(parameters) - {"self"})
        if unknown:
            parser.error(
                f"argument --algo-kwargs: expected keywords of {cls.__name__}, got unknown {unknown} — "
                f"its keywords: {', '.join(k for k in parameters if k not in ('self', 'policy', 'env'))}"
            )
