"""``residual-mppi learn-dynamics``: the pipeline's command, with the customized planner's rounds (``--plan-rounds``).

The options of :func:`residual_mppi_gym.pipelines.learn_dynamics.build_parser`, and these for
``learn_dynamics(..., plan=PlanRounds(...))`` (:mod:`residual_mppi_gym.pipelines.plan_data`):

* ``--plan-rounds N``: after the first model, ``N − 1`` rounds that collect with the customized planner on the
  previous round's model (plus noise) and train again on everything; after each, the model measured on the
  planner's own held-out episodes (1: only that measurement). Needs ``--addon``.
* ``--plan-config LINE``: the planner, ``MPPIConfig(samples=500, horizon=5, ...)`` or its keywords alone,
  ``samples=500,horizon=5`` (read by :func:`residual_mppi_gym.tuning.parse_config_line`: literals only, nothing
  evaluated; default ``MPPIConfig()``'s fields).
* ``--plan-noise SHARE``, ``--plan-steps N``, ``--plan-held-out X``: ``PlanRounds.noise``, ``.steps``, ``.held_out``.

A ``ResidualMPPIWarning`` that the planner still leaves the data is printed in these words
(``--plan-rounds N``, not ``PlanRounds(rounds=N)``).
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Sequence
from typing import Any

from residual_mppi_gym.cli.common import _error
from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import integer

PROG = "residual-mppi learn-dynamics"

#: The rounds at most (each trains the model again on everything collected).
MAX_ROUNDS = 100

#: The objectives that score the env's basic reward (``PlanRounds.basic_reward``, which no flag gives).
BASIC_OBJECTIVES = ("guided", "full", "valued")

#: The warning's call in Python, and the flag that says it on the command line.
_SUGGESTION = re.compile(r"learn_dynamics\(\.\.\., plan=PlanRounds\(planner=config, rounds=(\d+)\)\)")


def add_plan_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--plan-*`` options (:class:`~residual_mppi_gym.pipelines.plan_data.PlanRounds`) to ``parser``."""
    from residual_mppi_gym.pipelines.arguments import MAX_STEPS, held_out_argument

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
    """``residual-mppi learn-dynamics``: the pipeline's command (:mod:`~residual_mppi_gym.pipelines.learn_dynamics`)."""
    from residual_mppi_gym.errors import ResidualMPPIWarning
    from residual_mppi_gym.pipelines.learn_dynamics import build_parser, run_parsed

    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(PROG)
    add_plan_arguments(parser)
    args = parser.parse_args(argv)
    try:
        planned = plan_rounds(args)
    except (ValueError, TypeError) as exc:
        return _error("learn-dynamics", exc)
    plan, record = planned if planned is not None else (None, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResidualMPPIWarning)
        code = run_parsed(args, argv, plan=plan, plan_record=record)
    for warning in caught:
        if issubclass(warning.category, ResidualMPPIWarning):
            print(f"{PROG}: warning: {in_cli_words(str(warning.message))}", file=sys.stderr)
        else:
            warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
    return code
