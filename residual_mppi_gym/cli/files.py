"""``residual-mppi run BUNDLE`` (replay a customization bundle), ``residual-mppi upgrade PATH...`` (seal your old files)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import integer, output_dir

if TYPE_CHECKING:
    pass

from residual_mppi_gym.cli.common import EPISODES_WHY, MAX_EPISODES, _check_seed_range, _error, _existing_dir


def run_command(argv: Sequence[str] | None = None) -> int:
    """Replay a customization bundle: its env, prior, model, config and add-on, for N episodes."""
    import numpy as np

    from residual_mppi_gym.bundle import CustomizationBundle
    from residual_mppi_gym.errors import CorruptFileError, SpaceMismatchError, UntrustedFileError
    from residual_mppi_gym.eval.episodes import run_episode

    parser = argparse.ArgumentParser(prog="residual-mppi run", description=run_command.__doc__)
    parser.add_argument("bundle", help="a folder written by CustomizationBundle.save")
    parser.add_argument("--episodes", type=integer(1, MAX_EPISODES, why=EPISODES_WHY), default=5, help="episodes (default: 5)")
    parser.add_argument("--seed0", type=cli_args.seed, default=0, help="first reset seed (default: 0)")
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="the bundle is yours: allow rewards and models the package has not registered, any env id, "
        "SB3's unpickling loader (each can run code)",
    )
    parser.add_argument("--video", type=output_dir, default=None, metavar="DIR", help="record the first episode as an MP4 in DIR")
    args = parser.parse_args(argv)
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        _check_seed_range(args.seed0, args.episodes)
        _existing_dir("BUNDLE", args.bundle, "a bundle")
        bundle = CustomizationBundle.load(args.bundle, trusted=args.trusted)
    except (ValueError, FileNotFoundError, CorruptFileError, UntrustedFileError, SpaceMismatchError) as exc:
        return _error("run", exc)
    config = bundle.policy.planner.config
    addon_ref = f"{bundle.addon.target} {bundle.addon.kwargs or ''}"
    print(f"bundle {args.bundle}: {bundle.env_id} {bundle.env_kwargs or ''}; add-on {addon_ref}")
    print(f"planner: K={config.samples}, T={config.horizon}, λ={config.temperature:g}, ω′={config.prior_weight:g}")
    space = bundle.policy.action_space
    center = ((space.low + space.high) / 2).astype(space.dtype)  # only recorded: the wrapper plans its own action
    addon: Any = bundle.policy.addon_reward
    results = []
    for i, seed in enumerate(range(args.seed0, args.seed0 + args.episodes)):
        if i == 0 and args.video is not None:
            from gymnasium.wrappers import RecordVideo

            from residual_mppi_gym.eval.video import offscreen_rendering, require_video

            require_video()
            offscreen_rendering()
            env: Any = RecordVideo(bundle.make_customized_env(render_mode="rgb_array"), args.video, name_prefix="bundle",
                                   episode_trigger=lambda _: True, disable_logger=True)  # fmt: skip
        else:
            env = bundle.make_customized_env()
        try:
            # the add-on as the wrapper scored it on the executed transition (Box and Dict observations alike)
            reported = lambda obs, action, next_obs, info: float(info["addon_reward"])  # noqa: E731
            results.append(run_episode(env, lambda obs: center, addon, seed=seed, step_addon=reported))
        finally:
            env.close()
    for name in ("basic", "addon", "planning_ms"):
        values = np.array([getattr(r, name) for r in results])
        label = {"basic": "basic return", "addon": "add-on return", "planning_ms": "ms per step"}[name]
        print(f"{label:>14}: {values.mean():.2f} ± {values.std():.2f}")
    print(f"{args.episodes} episodes, seeds {args.seed0}..{args.seed0 + args.episodes - 1}")
    return 0


def upgrade_command(argv: Sequence[str] | None = None) -> int:
    """Rewrite files written before checksums, sealed (on your word that they are yours); verify the rest."""
    from residual_mppi_gym.eval.upgrade import SEALED, VERIFIED
    from residual_mppi_gym.eval.upgrade import upgrade as upgrade_paths

    parser = argparse.ArgumentParser(
        prog="residual-mppi upgrade",
        description=upgrade_command.__doc__,
        epilog="A file without a checksum is refused everywhere (it may be an old file, or one whose checksum entry "
        "was damaged). Upgrade only files you made: this reads them unverified and writes them back sealed.",
    )
    parser.add_argument("paths", nargs="+", metavar="PATH", help="files or folders (walked) of run dirs, models, datasets")
    args = parser.parse_args(argv)
    try:
        done = upgrade_paths(args.paths)
    except FileNotFoundError as exc:
        return _error("upgrade", exc)
    for path in done[SEALED]:
        print(f"sealed    {path}")
    for entry in done["corrupt"]:
        print(f"corrupt   {entry}", file=sys.stderr)
    print(f"{len(done[SEALED])} sealed, {len(done[VERIFIED])} already sealed and verified, {len(done['skipped'])} skipped "
          f"(not a file this package writes), {len(done['corrupt'])} corrupt (left as they are)")  # fmt: skip
    return 1 if done["corrupt"] else 0
