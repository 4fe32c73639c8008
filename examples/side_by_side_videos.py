"""The prior beside its Residual-MPPI customization, one MP4 per task (docs/media/, linked from docs/ecosystem.md).

python examples/side_by_side_videos.py [--out docs/media] [--steps 300]

HalfCheetah: the shipped SAC prior and its learned model at K=1000 (the demo's K); the add-on keeps the hind leg
still. Racetrack: the shipped PPO prior and its split-state model at the task's row; the add-on keeps the car on
the tarmac. Both seed 0. Needs the ``video`` extra (moviepy); MuJoCo renders offscreen with MUJOCO_GL=egl.
"""

import argparse
import dataclasses

from residual_mppi_gym.eval.video import offscreen_rendering, record_comparison
from residual_mppi_gym.tasks import get_task

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="docs/media")
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    offscreen_rendering()
    for name, samples in (("halfcheetah", 1000), ("racetrack", None)):
        task = get_task(name)
        config = task.config if samples is None else dataclasses.replace(task.config, samples=samples)
        path, totals = record_comparison(task, args.out, steps=args.steps, config=config, fps=30)
        summary = "; ".join(f"{side}: basic {t['basic']:.1f}, add-on {t['addon']:.1f}" for side, t in totals.items())
        print(f"{path} ({args.steps} steps, K={config.samples}, seed 0): {summary}")
