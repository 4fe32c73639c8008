"""Task presets: a customization problem each, usable on its own.

``pendulum`` (a quick demo with an exact model) and the paper's MuJoCo tasks ``halfcheetah``,
``hopper``, ``swimmer``, ``ant`` (:mod:`residual_mppi_gym.tasks.mujoco`), and ``halfcheetah-bc``
(HalfCheetah customizing an imitation-learned prior, the paper's IL appendix), ``racetrack``
(the paper's GTS racing task on highway-env's racetrack, :mod:`residual_mppi_gym.tasks.racetrack`, built
from :mod:`residual_mppi_gym.racing`), ``racetrack-grip`` (the same on a grip-limited car, whose corners need
braking), and
``pointmaze`` (a goal-conditioned task: gymnasium-robotics' PointMaze with Dict observations, a HER prior
and a hazard disc to avoid, :mod:`residual_mppi_gym.tasks.pointmaze`).
"""

from residual_mppi_gym.tasks.base import Task
from residual_mppi_gym.tasks.mujoco import ANT, HALFCHEETAH, HALFCHEETAH_BC, HOPPER, MUJOCO_TASKS, SWIMMER
from residual_mppi_gym.tasks.pendulum import PENDULUM
from residual_mppi_gym.tasks.pointmaze import POINTMAZE
from residual_mppi_gym.tasks.racetrack import RACETRACK, RACETRACK_GRIP

TASKS: dict[str, Task] = {
    task.name: task for task in (PENDULUM, *MUJOCO_TASKS, HALFCHEETAH_BC, RACETRACK, RACETRACK_GRIP, POINTMAZE)
}


def get_task(name: str) -> Task:
    """The task called ``name``; a clear ``KeyError`` lists the others."""
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"unknown task {name!r}; available: {sorted(TASKS)}") from None


__all__ = [
    "ANT",
    "HALFCHEETAH",
    "HALFCHEETAH_BC",
    "HOPPER",
    "MUJOCO_TASKS",
    "PENDULUM",
    "POINTMAZE",
    "RACETRACK",
    "RACETRACK_GRIP",
    "SWIMMER",
    "TASKS",
    "Task",
    "get_task",
]
