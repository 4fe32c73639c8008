"""Plot the planners' Hopper falls of a Table 1 run directory: torso height and pitch before each fall, beside the prior.

One panel column per fallen episode (``--falls METHOD:SEED ...``): its height ``z`` and, where the episode file
records it, its torso pitch (trace key ``angle``), over the last ``--window`` steps before the fall, with the same
seed's episodes of the ``--beside`` methods (the prior by default) for comparison. Hopper-v5's healthy range (pitch
within ±0.2 rad, z above 0.7) is drawn as dashed lines. Reads the episode files only (no replay): a few seconds.

Usage::

    python examples/hopper_falls_figure.py results/table1/hopper-K10000 \\
        --falls greedy:6 residual:6 residual:16 --out docs/figures/table1_hopper_falls.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

from residual_mppi_gym.eval.rundir import episode_path, read_episode
from residual_mppi_gym.rewards.mujoco import HOPPER_REWARD
from residual_mppi_gym.utils.figures import pyplot, save_figure


def trace(run: Path, method: str, seed: int) -> dict[str, list[float]]:
    """The episode file's per-step trace of ``method`` on ``seed`` (keys ``x``, ``z`` and, if recorded, ``angle``)."""
    path = episode_path(run, method, seed)
    record = read_episode(path, method, seed)  # checks the file's checksum
    if record is None:
        raise FileNotFoundError(f"{path}: no {method} episode for seed {seed} in {run}")
    return record["trace"]


def fallen_episode(text: str) -> tuple[str, int]:
    """``"METHOD:SEED"`` as ``(method, seed)``; a clear error for anything else."""
    method, _, seed = text.rpartition(":")
    if not method or not seed.isdigit():
        raise argparse.ArgumentTypeError(f"expected METHOD:SEED (e.g. residual:6), got {text!r}")
    return method, int(seed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a Hopper run directory of residual-mppi evaluate")
    parser.add_argument(
        "--falls", nargs="+", required=True, type=fallen_episode, help="METHOD:SEED of each fallen episode to plot"
    )
    parser.add_argument("--beside", nargs="*", default=["prior"], help="methods drawn on the same seed for comparison")
    parser.add_argument("--window", type=int, default=150, help="steps before the fall shown")
    parser.add_argument("--out", type=Path, required=True, help="the figure (.png)")
    args = parser.parse_args()
    falls: list[tuple[str, int]] = args.falls
    plt = pyplot()
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    names = list(dict.fromkeys([*(m for m, _ in falls), *args.beside]))
    colors = {name: cycle[i % len(cycle)] for i, name in enumerate(names)}  # one colour per method in every panel
    fig, axes = plt.subplots(2, len(falls), figsize=(4.2 * len(falls), 5.4), sharex="col", squeeze=False)
    for col, (method, seed) in enumerate(falls):
        fallen = trace(args.run, method, seed)
        end = len(fallen["z"])
        start = max(0, end - args.window)
        for name in [method, *[m for m in args.beside if m != method]]:
            data = fallen if name == method else trace(args.run, name, seed)
            steps = range(start, min(len(data["z"]), end + 20))
            style = {"lw": 2.2 if name == method else 1.0, "color": colors[name], "alpha": 1.0 if name == method else 0.8}
            axes[0, col].plot(steps, [data["z"][t] for t in steps], label=name, **style)
            if "angle" in data:
                axes[1, col].plot(steps, [data["angle"][t] for t in steps], label=name, **style)
        axes[0, col].axhline(HOPPER_REWARD.z_range[0], color="k", ls="--", lw=0.8)
        for bound in HOPPER_REWARD.angle_range:
            axes[1, col].axhline(bound, color="k", ls="--", lw=0.8)
        axes[0, col].set_title(f"{method}, seed {seed}: ends at step {end}")
        axes[0, col].set_ylabel("z (m)")
        axes[1, col].set_ylabel("torso pitch (rad)")
        axes[1, col].set_xlabel("step")
        axes[0, col].legend(fontsize=8)
        axes[0, col].grid(alpha=0.3)
        axes[1, col].grid(alpha=0.3)
    fig.tight_layout()
    print(save_figure(fig, args.out))


if __name__ == "__main__":
    main()
