"""Videos of a task: the prior beside its Residual-MPPI customization, on the same seed.

Rendering needs the ``video`` extra (moviepy, which Gymnasium's ``RecordVideo`` and
``save_video`` write MP4 with). MuJoCo tasks render offscreen with ``MUJOCO_GL=egl`` (set it
before anything imports ``mujoco``; :func:`offscreen_rendering` does where nothing is set and
no display exists). Any single episode of a customized env can also be recorded with
Gymnasium's own ``RecordVideo(ResidualMPPIWrapper(env, ...), folder)``: the wrapper renders
what the env renders.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from residual_mppi_gym.planner.config import MPPIConfig
from residual_mppi_gym.tasks import Task, get_task
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers import AddonRewardWrapper, ResidualMPPIWrapper


def offscreen_rendering() -> None:
    """Pick MuJoCo's offscreen EGL backend when no ``MUJOCO_GL`` is set and there is no display."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def require_video() -> None:
    """Raise a clear ``ImportError`` unless moviepy (the ``video`` extra) is installed."""
    if importlib.util.find_spec("moviepy") is None:
        raise ImportError("writing videos needs moviepy: pip install 'residual-mppi-gym[video]'")


def _label(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` ``(H, W, 3)`` with ``text`` in its top-left corner (white on a dark box)."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    box = draw.textbbox((6, 6), text)
    draw.rectangle((box[0] - 3, box[1] - 3, box[2] + 3, box[3] + 3), fill=(0, 0, 0))
    draw.text((6, 6), text, fill=(255, 255, 255))
    return np.asarray(image)


def episode_frames(
    env: Any, seed: int, steps: int, prior: Any | None = None, label: str = ""
) -> tuple[list[np.ndarray], dict[str, float]]:
    """Render one episode of ``env`` (``render_mode="rgb_array"``): its frames and returns.

    Args:
        env: The env; with ``prior``, a plain env driven by ``prior.predict``; without, a
            :class:`~residual_mppi_gym.ResidualMPPIWrapper` env (it plans, ``step(None)``).
        seed: The reset seed.
        steps: Most steps.
        prior: The policy that acts, or ``None`` for a customized env.
        label: Text drawn on every frame, with the running add-on return.

    Returns:
        ``steps + 1`` frames at most (the reset's, then one per step) and
        ``{"basic": ..., "addon": ..., "steps": ...}``.
    """
    obs, _ = env.reset(seed=seed)
    totals = {"basic": 0.0, "addon": 0.0, "steps": 0.0}
    frames = [_label(env.render(), f"{label}  add-on 0.0")]
    for _ in tqdm(range(steps), desc=label or "episode", leave=False):
        # None: the customized env plans (and checks) its own action
        action = None if prior is None else require_finite_action(prior.predict(obs, deterministic=True)[0], "the prior's action")
        obs, _, terminated, truncated, info = env.step(action)
        totals["basic"] += float(info["basic_reward"])
        totals["addon"] += float(info["addon_reward"])
        totals["steps"] += 1
        frames.append(_label(env.render(), f"{label}  add-on {totals['addon']:.1f}"))
        if terminated or truncated:
            break
    return frames, totals


def side_by_side(left: list[np.ndarray], right: list[np.ndarray]) -> list[np.ndarray]:
    """Frames of two episodes next to each other; the shorter one holds its last frame."""
    count = max(len(left), len(right))

    def at(frames: list[np.ndarray], i: int) -> np.ndarray:
        return frames[min(i, len(frames) - 1)]

    return [np.concatenate([at(left, i), at(right, i)], axis=1) for i in range(count)]


def record_comparison(
    task: str | Task,
    folder: str | os.PathLike[str],
    *,
    seed: int = 0,
    steps: int = 300,
    config: MPPIConfig | None = None,
    name: str | None = None,
    fps: int | None = None,
) -> tuple[Path, dict[str, dict[str, float]]]:
    """Write an MP4 of the task's prior (left) beside its Residual-MPPI customization (right), same seed.

    Args:
        task: A task preset (or its name).
        folder: Where the video goes.
        seed: The reset seed of both episodes.
        steps: Most steps of each.
        config: The planner's config (default: the task's).
        name: The file's name prefix (default ``"<task>-prior-vs-residual-mppi"``).
        fps: Frames per second (default: the env's ``render_fps``, else 30).

    Returns:
        The MP4's path and each side's ``{"basic", "addon", "steps"}``.

    Raises:
        ImportError: without moviepy (the ``video`` extra).
    """
    require_video()
    offscreen_rendering()
    from gymnasium.utils.save_video import save_video

    task = get_task(task) if isinstance(task, str) else task
    prior = task.load_prior()
    config = task.config if config is None else config
    plain = AddonRewardWrapper(task.make_env(render_mode="rgb_array", max_episode_steps=steps), task.addon_reward)
    left, prior_totals = episode_frames(plain, seed, steps, prior=prior, label="prior")
    env = task.make_env(render_mode="rgb_array", max_episode_steps=steps)
    custom = ResidualMPPIWrapper(env, prior, task.addon_reward, task.dynamics(), config=config)
    right, custom_totals = episode_frames(custom, seed, steps, label="Residual-MPPI")
    fps = fps or int(plain.metadata.get("render_fps") or 30)
    plain.close()
    custom.close()
    prefix = name or f"{task.name}-prior-vs-residual-mppi"
    save_video(side_by_side(left, right), os.fspath(folder), fps=fps, name_prefix=prefix, episode_trigger=lambda _: True)
    # save_video names the file <prefix>-episode-0.mp4
    return Path(folder) / f"{prefix}-episode-0.mp4", {"prior": prior_totals, "residual-mppi": custom_totals}
