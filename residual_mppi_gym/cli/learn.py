"""``residual-mppi learn-dynamics``: the command of :mod:`residual_mppi_gym.pipelines.learn_dynamics`.

:func:`build_parser` holds its options: the env, the prior, the data and the model's training
(:class:`~residual_mppi_gym.pipelines.learn_dynamics.LearnConfig`'s fields, :mod:`~.learn_arguments`' types), and
these for ``learn_dynamics(..., plan=PlanRounds(...))`` (:mod:`residual_mppi_gym.pipelines.plan_data`):

* ``--plan-rounds N``: after the first model, ``N − 1`` rounds that collect with the customized planner on the
  previous round's model (plus noise) and train again on everything; after each, the model measured on the
  planner's own held-out episodes (1: only that measurement). Needs ``--addon``.
* ``--plan-config LINE``: the planner, ``MPPIConfig(samples=500, horizon=5, ...)`` or its keywords alone,
  ``samples=500,horizon=5`` (read by :func:`residual_mppi_gym.tuning.parse_config_line`: literals only, nothing
  evaluated; default ``MPPIConfig()``'s fields).
* ``--plan-noise SHARE``, ``--plan-steps N``, ``--plan-held-out X``: ``PlanRounds.noise``, ``.steps``, ``.held_out``.

A ``ResidualMPPIWarning`` that the planner still leaves the data is printed in these words
(``--plan-rounds N``, not ``PlanRounds(rounds=N)``). It writes ``model.pt`` and ``manifest.json``, prints the report's
summary, and exits 2 after a one-line error on bad input (:func:`run_parsed`).
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from residual_mppi_gym.cli.common import _error, warnings_in_flags
from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import integer

if TYPE_CHECKING:
    from residual_mppi_gym.pipelines.plan_data import PlanRounds

PROG = "residual-mppi learn-dynamics"

#: The rounds at most (each trains the model again on everything collected).
MAX_ROUNDS = 100

#: The objectives that score the env's basic reward (``PlanRounds.basic_reward``, which no flag gives).
BASIC_OBJECTIVES = ("guided", "full", "valued")

#: The warning's call in Python, and the flag that says it on the command line.
_SUGGESTION = re.compile(r"learn_dynamics\(\.\.\., plan=PlanRounds\(planner=config, rounds=(\d+)\)\)")


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The command line of :func:`learn_dynamics_command`: the pipeline's options, then the ``--plan-*`` ones."""
    from residual_mppi_gym.cli.learn_arguments import MAX_STEPS, held_out_argument, noise_argument
    from residual_mppi_gym.pipelines.collection import PRIOR_NOISE
    from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig
    from residual_mppi_gym.utils.cli_args import output_dir
    from residual_mppi_gym.utils.pipeline import add_config_arguments, json_object

    description = (
        "Collect with the prior's exploration noise, train the multi-step MLPDynamics, measure it on held-out episodes; "
        "write model.pt and manifest.json"
    )
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--env-id", required=True, help="Gymnasium id (Box actions; Box or Dict observations)")
    parser.add_argument("--env-kwargs", type=json_object, default={}, help="JSON object of gym.make keywords")
    parser.add_argument("--prior", required=True, help="a shipped prior's name (e.g. pendulum_sac) or an SB3 model.zip / "
                        "prior folder (needs --trusted)")  # fmt: skip
    parser.add_argument("--trusted", action="store_true", help="allow a --prior path (SB3 model zips unpickle entries and can "
                        "execute code) and an --addon MODULE:NAME the package does not register (importing runs its "
                        "code): only for files you made or trust")  # fmt: skip
    parser.add_argument("--algo", default=None, help="the SB3 algorithm of a bare --prior model.zip (SAC, PPO, ...)")
    parser.add_argument(
        "--steps",
        type=integer(1, MAX_STEPS, why="transitions kept in memory"),
        required=True,
        help="transitions to collect in all (training and held-out)",
    )
    parser.add_argument("--out", required=True, type=output_dir, help="folder of model.pt and manifest.json")
    parser.add_argument("--held-out", type=held_out_argument, default=0.2, help="held-out share of --steps (0 < x < 1) or "
                        "number of transitions, collected as episodes of their own (default: 0.2)")  # fmt: skip
    parser.add_argument("--noise", type=noise_argument, default=PRIOR_NOISE, help="'prior': actions sampled from the prior's own "
                        "distribution "
                        "(default); a number σ: Gaussian noise of std σ around its deterministic action")  # fmt: skip
    parser.add_argument(
        "--seed", type=cli_args.seed, default=0, help="seed of the collection (held-out: seed + 1), weights and training"
    )
    parser.add_argument("--episode-steps", type=cli_args.episode_steps, default=None,
                        help="time limit of the episodes (default: the env's)")  # fmt: skip
    parser.add_argument("--addon", default=None, help="a task preset (its add-on) or MODULE:NAME of a reward r_R(obs, "
                        "action, next_obs): also rank held-out windows by it")  # fmt: skip
    parser.add_argument("--simulator", action="store_true", help="with --addon on a MuJoCo env: also rank K samples against "
                        "the true simulator")  # fmt: skip
    parser.add_argument("--torch-threads", type=cli_args.threads, default=1, help="torch.set_num_threads (default: 1)")
    add_config_arguments(parser.add_argument_group("model and training"), LearnConfig, flags={"learning_rate": "--lr"},
                         skip=("progress",))  # fmt: skip
    parser.add_argument("--no-progress", action="store_true", help="no progress bars (shown on stderr by default)")
    _harden(parser)
    add_plan_arguments(parser)
    return parser


def _harden(parser: argparse.ArgumentParser) -> None:
    """Bounded types for the options typed plain ``int`` or ``float`` (:func:`~residual_mppi_gym.utils.cli_args.harden`)."""
    from residual_mppi_gym.utils.cli_args import positive, real

    share = real(0.0, 1.0, low_open=True, high_open=True)
    cli_args.harden(
        parser,
        {
            "train_steps": integer(1, 10**9),
            "horizon": integer(1, 1000),
            "discount": real(0.0, 1.0),
            "batch_size": integer(1, 2**20),
            "learning_rate": positive,
            "eval_every": integer(1, 10**9),
            "patience": integer(1, 10**6),
            "val_fraction": share,
            "hidden": integer(1, 2**16, why="units of a hidden layer"),
            "ranking_horizon": integer(1, 1000),
            "ranking_discount": real(0.0, 1.0),
            "top_k": integer(1, 10**6),
            "simulator_samples": cli_args.samples,
            "simulator_noise_std": cli_args.non_negative,
            "simulator_episodes": integer(1, 10_000),
        },
    )


def add_plan_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--plan-*`` options (:class:`~residual_mppi_gym.pipelines.plan_data.PlanRounds`) to ``parser``."""
    from residual_mppi_gym.cli.learn_arguments import MAX_STEPS, held_out_argument

    group = parser.add_argument_group(
        "data where the plan goes (learn_dynamics' plan=PlanRounds(...); needs --addon)",
        "Round 1 is the model above; each later round collects with the customized planner on the previous round's "
        "model, adds it to the training data and trains again. After every round the model is measured on the "
        "planner's own held-out episodes: the report's 'round r model on its planner's ...' lines and the manifest's "
        "report.coverage.",
    )
    group.add_argument("--plan-rounds", type=integer(1, MAX_ROUNDS), default=None, metavar="N",
                       help="rounds in all (1: only measure the planner's coverage; 2: one round of its own data; "
                       "default: none, the prior's data only)")  # fmt: skip
    group.add_argument("--plan-config", default=None, metavar="LINE",
                       help="the planner you will run: 'samples=500,horizon=5' or 'MPPIConfig(samples=500, horizon=5)', "
                       "literal keywords of MPPIConfig (default: MPPIConfig()'s)")  # fmt: skip
    group.add_argument("--plan-noise", type=cli_args.non_negative, default=None, metavar="SHARE",
                       help="std of the Gaussian noise on the planned actions, a share of each action's half range "
                       "(default: 0.1; 0: none)")  # fmt: skip
    group.add_argument("--plan-steps", type=integer(1, MAX_STEPS, why="transitions kept in memory"), default=None,
                       metavar="N", help="transitions each later round collects (default: half the first round's "
                       "training transitions)")  # fmt: skip
    group.add_argument("--plan-held-out", type=held_out_argument, default=None, metavar="X",
                       help="the planner's held-out transitions measured after each round: a share of --plan-steps "
                       "(0 < x < 1) or a number (default: 0.2)")  # fmt: skip


def plan_config(text: str) -> Any:
    """The ``MPPIConfig`` of ``--plan-config``: an ``MPPIConfig(...)`` line or its keywords ``name=value,...`` alone.

    Raises:
        ValueError: not such a line, a field ``MPPIConfig`` does not have, or a value it refuses (the message names
            ``--plan-config`` and what came).
    """
    from residual_mppi_gym.tuning import parse_config_line

    line = text.strip()
    if not line.startswith("MPPIConfig("):
        line = f"MPPIConfig({line})"
    try:
        return parse_config_line(line)
    except (ValueError, TypeError) as exc:
        raise ValueError(
            f"--plan-config: expected keywords of MPPIConfig such as 'samples=500,horizon=5', got {text!r} ({exc})"
        ) from None


def plan_rounds(args: argparse.Namespace) -> tuple[Any, dict[str, Any]] | None:
    """The :class:`~residual_mppi_gym.pipelines.plan_data.PlanRounds` of the ``--plan-*`` options and its record.

    Returns:
        ``(plan, record)``, or ``None`` without ``--plan-rounds``.

    Raises:
        ValueError: a ``--plan-*`` option without ``--plan-rounds``, ``--plan-rounds`` without ``--addon``, a bad
            ``--plan-config``, or one that needs the basic reward or the termination predicate (no flag gives them).
    """
    from residual_mppi_gym.pipelines.plan_data import PlanRounds
    from residual_mppi_gym.tuning import config_line

    others = {"--plan-config": args.plan_config, "--plan-noise": args.plan_noise, "--plan-steps": args.plan_steps,
              "--plan-held-out": args.plan_held_out}  # fmt: skip
    if args.plan_rounds is None:
        given = [flag for flag, value in others.items() if value is not None]
        if given:
            raise ValueError(f"{given[0]}: expected it with --plan-rounds N (the planner's rounds), got no --plan-rounds")
        return None
    if args.addon is None:
        raise ValueError("--plan-rounds runs the customized planner, which needs the add-on: give --addon")
    planner = plan_config(args.plan_config) if args.plan_config is not None else PlanRounds().planner
    if planner.objective in BASIC_OBJECTIVES:
        raise ValueError(f"--plan-config: objective={planner.objective!r} scores the env's basic reward, which the command "
                         "line does not take: use the residual objective (the default), or PlanRounds(basic_reward=...) "
                         "from Python")  # fmt: skip
    if planner.termination in ("mask", "stop") or planner.do_no_harm:
        what = "do_no_harm=True" if planner.do_no_harm else f"termination={planner.termination!r}"
        raise ValueError(f"--plan-config: {what} needs the env's termination predicate, which the command line does not "
                         "take: leave it out, or PlanRounds(terminated=...) from Python")  # fmt: skip
    chosen = {"noise": args.plan_noise, "steps": args.plan_steps, "held_out": args.plan_held_out}
    plan = PlanRounds(planner, rounds=args.plan_rounds, **{k: v for k, v in chosen.items() if v is not None})
    record = {"rounds": plan.rounds, "planner": config_line(planner), "steps": plan.steps, "held_out": plan.held_out,
              "noise": plan.noise}  # fmt: skip
    return plan, record


def in_cli_words(message: str) -> str:
    """A :mod:`~residual_mppi_gym.pipelines.plan_data` warning's Python call said as ``--plan-rounds N``."""
    return _SUGGESTION.sub(lambda m: f"--plan-rounds {m.group(1)}", message)


def learn_dynamics_command(argv: Sequence[str] | None = None) -> int:
    """``residual-mppi learn-dynamics``: :func:`build_parser`'s options to :func:`run_parsed`, the planner's warnings in flags."""
    from residual_mppi_gym.errors import ResidualMPPIWarning

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        planned = plan_rounds(args)
    except (ValueError, TypeError) as exc:
        return _error("learn-dynamics", exc)
    plan, record = planned if planned is not None else (None, None)
    with warnings_in_flags(PROG, in_cli_words), warnings.catch_warnings():
        warnings.simplefilter("always", ResidualMPPIWarning)
        return run_parsed(args, argv, plan=plan, plan_record=record)


def run_parsed(
    args: argparse.Namespace, argv: Sequence[str], *, plan: PlanRounds | None = None, plan_record: dict[str, Any] | None = None
) -> int:
    """The command of :func:`build_parser`'s parsed ``args``: learn, write the files, print the report's summary.

    Args:
        args: :func:`build_parser`'s parsed options.
        argv: The command line they were parsed from (recorded in the manifest's ``"reproduce"``).
        plan: The planner's rounds (:func:`~residual_mppi_gym.pipelines.learn_dynamics.learn_dynamics`'s ``plan=``), or
            ``None``.
        plan_record: What the manifest records of ``plan`` (under ``"plan"``), e.g. its options as given.

    Returns:
        0, or 2 after a one-line error on stderr (bad input, found before anything is written).
    """
    import gymnasium as gym
    import torch

    from residual_mppi_gym.cli.learn_arguments import addon_argument, check_steps_memory, make_env_argument, prior_record
    from residual_mppi_gym.errors import UntrustedFileError
    from residual_mppi_gym.pipelines.arguments import load_prior_argument
    from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig, learn_dynamics, save_learned
    from residual_mppi_gym.utils.cli_args import cli_words
    from residual_mppi_gym.utils.pipeline import config_from_args, config_record, reproduce_command

    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(args.torch_threads)
        config = config_from_args(LearnConfig, args, progress=not args.no_progress)
        addon = addon_argument(args.addon, trusted=args.trusted) if args.addon is not None else None
        limit = {} if args.episode_steps is None else {"max_episode_steps": args.episode_steps}
        env = make_env_argument(args.env_id, args.env_kwargs, limit)
        check_steps_memory(env, args.steps)
        prior = load_prior_argument(args.prior, trusted=args.trusted, algo=args.algo)
        model, report = learn_dynamics(env, prior, args.steps, held_out=args.held_out, noise=args.noise, config=config,
                                       seed=args.seed, addon=addon, simulator=args.simulator, plan=plan)  # fmt: skip
        env.close()
        about = {
            "env_id": args.env_id,
            "env_kwargs": args.env_kwargs,
            "episode_steps": args.episode_steps,
            "prior": prior_record(args.prior),
            "addon": args.addon,
            "noise": report.noise,
            "seed": args.seed,
            "held_out": args.held_out,
            "steps": args.steps,
            "config": config_record(config),
            **({"plan": plan_record} if plan_record is not None else {}),
        }
        manifest = save_learned(args.out, model, report, about, command=reproduce_command(PROG, argv))
    except UntrustedFileError as exc:
        print(f"{PROG}: error: {cli_words(str(exc))}", file=sys.stderr)
        return 2
    except (ValueError, TypeError, FileNotFoundError, gym.error.Error) as exc:
        print(f"{PROG}: error: {cli_words(str(exc))}", file=sys.stderr)
        return 2
    finally:
        torch.set_num_threads(previous)
    print(report.summary())
    digest = manifest["files"]["model.pt"]["sha256"]
    print(f"wrote {Path(args.out) / 'model.pt'} (sha256 {digest[:12]}...) and manifest.json")
    return 0
