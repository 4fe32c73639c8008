"""Task presets: a customization problem each, usable on its own."""

from residual_mppi_gym.tasks.base import Task
from residual_mppi_gym.tasks.pendulum import PENDULUM

TASKS: dict[str, Task] = {PENDULUM.name: PENDULUM}


def get_task(name: str) -> Task:
    """The task called ``name``; a clear ``KeyError`` lists the others."""
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"unknown task {name!r}; available: {sorted(TASKS)}") from None


__all__ = ["PENDULUM", "TASKS", "Task", "get_task"]
