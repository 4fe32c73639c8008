"""``residual-mppi bench-row``: the largest ``K`` a task's planner affords at a control rate on this machine."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from residual_mppi_gym.cli.common import TASK_HELP, _error, _task, add_precision_option
from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import integer, positive


def bench_row_command(argv: Sequence[str] | None = None) -> int:
    """Time a task's planner at growing K on this machine; print the largest K whose p99 step keeps to --hz."""
    import torch

    from residual_mppi_gym.eval.rate import measure_rate

    parser = argparse.ArgumentParser(prog="residual-mppi bench-row", description=bench_row_command.__doc__)
    parser.add_argument("--task", required=True, help=TASK_HELP + " (its shipped prior and model)")
    parser.add_argument("--hz", type=positive, required=True, help="the control rate (steps per second), e.g. 20")
    parser.add_argument("--horizon", type=cli_args.horizon, default=None, help="T (default: the task's)")
    parser.add_argument("--plans", type=integer(2, 100_000), default=30, help="planning steps timed per K (default: 30)")
    parser.add_argument("--start", type=cli_args.samples, default=64, help="the first K (default: 64)")
    parser.add_argument("--max-samples", type=cli_args.samples, default=2**17, help="K at most (default: 131072)")
    parser.add_argument("--block", type=cli_args.samples, default=None, help="deadline_block of the suggested deadline "
                        "(default: the task's config's)")  # fmt: skip
    parser.add_argument("--threads", type=cli_args.threads, default=1, help="torch threads (default: 1)")
    add_precision_option(parser, "the printed row names what it resolved to")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (shown on stderr by default)")
    args = parser.parse_args(argv)
    try:
        task = _task(args.task)
        if args.start > args.max_samples:
            raise ValueError(f"--start: expected at most --max-samples ({args.max_samples}), got {args.start}")
    except (ValueError, KeyError) as exc:
        return _error("bench-row", exc)
    previous = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        result = measure_rate(task, args.hz, horizon=args.horizon, plans=args.plans, start=args.start,
                              max_samples=args.max_samples, precision=args.precision, block=args.block,
                              progress=not args.no_progress)  # fmt: skip
    finally:
        torch.set_num_threads(previous)
    print(result.table())
    print(result.advice())
    return 0
