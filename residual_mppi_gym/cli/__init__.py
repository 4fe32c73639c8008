"""``residual-mppi``: the command line.

==========================  ========================================================================
``demo``                    prior vs Residual-MPPI on HalfCheetah (``--task pendulum``: the quick one)
``evaluate``                the paper's Table 1 study of a task: resumable, serial or on Ray
``report DIR``              rebuild a run directory's tables and figures from its episode files
``pattern DIR...``          the paper's pattern (Residual-MPPI against each baseline, paired by seed)
``ablate``                  the paper's planning ablations: one hyperparameter varied, a figure
``train-prior``             train a prior (:mod:`residual_mppi_gym.pipelines.train_prior`)
``learn-dynamics``          learn a dynamics model (:mod:`~.learn`, on :mod:`residual_mppi_gym.pipelines.learn_dynamics`)
``tune``                    tune a planner: a task's, or a user env's by flags (:mod:`residual_mppi_gym.tuning`)
``bench-row``               the largest K a task's planner affords at ``--hz`` on this machine (:mod:`~.bench`)
``run BUNDLE``              replay a customization bundle
``upgrade PATH...``         rewrite your own files from before checksums, sealed (:mod:`residual_mppi_gym.eval.upgrade`)
==========================  ========================================================================

Bad input exits with status 2 and one line on stderr, ``residual-mppi COMMAND: error: ...``
(argparse's own errors print its usage line first), never a traceback: every numeric option has a
bounded type (:mod:`residual_mppi_gym.utils.cli_args`), folders are checked before the work
starts, ``K``·``T`` are checked against the memory available, and the env is built once from
``--env-kwargs`` first. Set ``RESIDUAL_MPPI_DEBUG=1`` to get the traceback instead (for developers).

One module per group of commands, each thin (parse, check, call the package, print): :mod:`~.harness`
(``demo``, ``evaluate``, ``report``, ``pattern``, ``ablate``), :mod:`~.tune`, :mod:`~.bench` (``bench-row``),
:mod:`~.files` (``run``, ``upgrade``), :mod:`~.learn` (``learn-dynamics``: its parser, the planner's rounds
``--plan-rounds``, and the run; :mod:`~.learn_arguments`, its option types); ``train-prior`` is its pipeline's own
parser; :mod:`~.common` holds what they share.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

from residual_mppi_gym.cli.bench import bench_row_command
from residual_mppi_gym.cli.common import _error, warnings_in_flags
from residual_mppi_gym.cli.files import run_command, upgrade_command
from residual_mppi_gym.cli.harness import ablate_command, demo_command, evaluate_command, pattern_command, report_command
from residual_mppi_gym.cli.learn import learn_dynamics_command
from residual_mppi_gym.cli.tune import tune_command
from residual_mppi_gym.utils import cli_args

USAGE = """usage: residual-mppi COMMAND [options]   (residual-mppi COMMAND --help for each)

commands:
  demo          customize the shipped HalfCheetah SAC prior; prints prior vs Residual-MPPI (a few minutes)
  evaluate      rerun the paper's Table 1 study for a task (resumable, --workers N on Ray)
  report DIR    rebuild a run directory's results.json, results.md and figures from its episodes
  pattern DIR...  Residual-MPPI against each baseline, paired by seed (docs/results.md's pattern table)
  ablate        vary one planning hyperparameter (the paper's ablations): JSON and a figure
  train-prior   train a prior with checkpoints and a manifest
  learn-dynamics  learn a dynamics model from a prior: collect with exploration noise, train, held-out errors
                  (--plan-rounds N: then collect where the customized planner goes, and train again)
  tune          choose σ, λ, ω′ (and K, T under --budget-ms) by short episodes, of a --task or your --env-id
  bench-row     time a task's planner on this machine: the largest K whose p99 step keeps to --hz, and a deadline
  run BUNDLE    replay a customization bundle (CustomizationBundle.save): its env, prior, model, config, add-on
  upgrade PATH...  rewrite your files from before checksums, sealed (a file without a checksum is refused)
"""


def _train_prior(argv: Sequence[str]) -> int:
    from residual_mppi_gym.pipelines.train_prior import main as train_main

    train_main(argv, prog="residual-mppi train-prior")
    return 0


COMMANDS = {
    "demo": demo_command,
    "evaluate": evaluate_command,
    "report": report_command,
    "pattern": pattern_command,
    "ablate": ablate_command,
    "train-prior": _train_prior,
    "learn-dynamics": learn_dynamics_command,
    "tune": tune_command,
    "bench-row": bench_row_command,
    "run": run_command,
    "upgrade": upgrade_command,
}


def importable_from_cwd() -> None:
    """Let ``MODULE:NAME`` flags (``--addon my_rewards:r``, ``--env-id my_envs:MyEnv-v0``) name modules in the cwd.

    ``python -m`` puts the current folder on ``sys.path``; the ``residual-mppi`` console script does not, so a
    module beside the user (as the README's ``my_rewards.py``) would not import. The folder is appended, after
    every installed package, so a file there never shadows one. Importing still needs ``--trusted``.
    """
    here = os.getcwd()
    if not any(os.path.abspath(entry or os.curdir) == here for entry in sys.path):
        sys.path.append(here)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``residual-mppi``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0
    if not argv or argv[0] not in COMMANDS:
        if argv:
            print(f"residual-mppi: error: expected a command ({', '.join(COMMANDS)}), got {argv[0]!r}", file=sys.stderr)
        print(USAGE, file=sys.stderr)
        return 2
    command = argv[0]
    importable_from_cwd()
    try:
        with warnings_in_flags(f"residual-mppi {command}"):  # the package's warnings in flags, when raised
            return COMMANDS[command](argv[1:]) or 0
    except cli_args.user_errors() as exc:  # bad input found inside a command: one line, not a traceback
        return _error(command, exc)
