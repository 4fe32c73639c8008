"""A training progress bar that also reads well in a log file (a niced background run's ``nohup`` output).

SB3's own ``progress_bar=True`` draws with ``rich``, which writes nothing to a file until the
run ends: a background run of hours shows no progress at all. This bar is plain ``tqdm``: in a
terminal it redraws every second, into a file every 30 s, so a log holds a line of steps, rate
and time left per 30 s (~100 bytes each, ~300 KB a day).
"""

from __future__ import annotations

import sys
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm


class TrainingProgress(BaseCallback):
    """Env steps done out of a ``learn`` call's total, with rate and time left.

    Args:
        desc: The bar's label (e.g. ``"SAC"`` or ``"refill"``).
        mininterval: Seconds between redraws; ``None``: 1 in a terminal, 30 otherwise.
    """

    def __init__(self, desc: str = "training", mininterval: float | None = None) -> None:
        super().__init__()
        self.desc = desc
        self.mininterval = mininterval
        self.bar: Any = None

    def _on_training_start(self) -> None:
        interval = self.mininterval
        if interval is None:
            interval = 1.0 if sys.stderr.isatty() else 30.0
        total = int(self.locals["total_timesteps"]) - self.model.num_timesteps
        self.bar = tqdm(total=total, desc=self.desc, unit="step", mininterval=interval, dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
