"""Videos: Gymnasium's RecordVideo around the customized env, and the side-by-side comparison, write real MP4s."""

import dataclasses

import numpy as np
import pytest
from gymnasium.wrappers import RecordVideo

from residual_mppi_gym import ResidualMPPIWrapper
from residual_mppi_gym.tasks import get_task

pytest.importorskip("moviepy")


def frame_count(path):
    from moviepy import VideoFileClip

    with VideoFileClip(str(path)) as clip:
        return sum(1 for _ in clip.iter_frames()), clip.size


@pytest.mark.parametrize(("name", "samples", "horizon"), [("halfcheetah", 64, 2), ("racetrack", 32, 4)])
def test_record_video_around_the_customized_env(name, samples, horizon, tmp_path):
    task = get_task(name)
    env = task.make_env(render_mode="rgb_array", max_episode_steps=8)
    config = dataclasses.replace(task.config, samples=samples, horizon=horizon)
    env = ResidualMPPIWrapper(env, task.load_prior(), task.addon_reward, task.dynamics(), config=config)
    env = RecordVideo(env, str(tmp_path), episode_trigger=lambda episode: True, name_prefix=name)
    env.reset(seed=0)
    steps = 0
    while True:
        *_, terminated, truncated, info = env.step(None)
        steps += 1
        assert "plan" in info
        if terminated or truncated:
            break
    env.close()
    (video,) = tmp_path.glob(f"{name}-episode-0.mp4")
    count, _ = frame_count(video)
    assert count == steps + 1  # the reset's frame and one per step


def test_side_by_side_comparison_of_prior_and_customized(tmp_path):
    from residual_mppi_gym.eval.video import record_comparison, side_by_side

    task = get_task("halfcheetah")
    config = dataclasses.replace(task.config, samples=64, horizon=2)
    path, totals = record_comparison(task, tmp_path, steps=6, config=config, fps=10)
    count, (width, height) = frame_count(path)
    assert count == 7 and totals["prior"]["steps"] == totals["residual-mppi"]["steps"] == 6
    single = task.make_env(render_mode="rgb_array")
    single.reset(seed=0)
    frame = single.render()
    assert (height, width) == (frame.shape[0], 2 * frame.shape[1])  # two frames side by side
    # the shorter episode holds its last frame
    a, b = [np.zeros((2, 3, 3), np.uint8)] * 2, [np.full((2, 3, 3), k, np.uint8) for k in range(3)]
    joined = side_by_side(a, b)
    assert len(joined) == 3 and joined[2].shape == (2, 6, 3) and joined[2][0, 5, 0] == 2
