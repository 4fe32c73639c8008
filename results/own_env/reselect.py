"""Re-select among a stored study's complete trials by three rules: the tuner's mean, a lower bound, a basic-loss penalty.

zero_config.md's "Session 30": ``python results/own_env/reselect.py sqlite:///STUDY.db`` on a study made by
``tune_config(..., storage=...)`` (its trials keep their per-seed episodes). For each complete trial: the paired mean
of total − the prior's total over the tuning seeds, that minus its SE, and that minus the mean per-seed loss of basic
reward against the prior's.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import optuna


def main() -> None:
    """Print each complete trial's three scores and the row each rule chooses."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = sys.argv[1]
    study = optuna.load_study(study_name=optuna.get_all_study_names(storage)[0], storage=storage)
    prior = {int(k): v for k, v in study.user_attrs["prior"].items()}
    seeds = study.user_attrs["settings"]["seeds"]
    rows = []
    for trial in study.get_trials(states=(optuna.trial.TrialState.COMPLETE,)):
        episodes = trial.user_attrs["episodes"]
        gain = np.array([e["total"] - prior[s]["total"] for e, s in zip(episodes, seeds, strict=True)])
        loss = np.array([max(0.0, prior[s]["basic"] - e["basic"]) for e, s in zip(episodes, seeds, strict=True)])
        lower = gain.mean() - gain.std(ddof=1) / math.sqrt(len(gain))
        rows.append((trial.number, trial.user_attrs["config"], gain.mean(), lower, gain.mean() - loss.mean(), loss.mean()))
        print(f"{trial.number:3d} mean {gain.mean():+7.2f} lower {lower:+7.2f} penalised {gain.mean() - loss.mean():+7.2f} "
              f"basic loss {loss.mean():6.2f}  {trial.user_attrs['config']}")  # fmt: skip
    for index, rule in ((2, "mean"), (3, "lower bound"), (4, "penalised")):
        best = max(rows, key=lambda row: row[index])
        print(f"{rule} -> trial {best[0]}: {best[1]}")


if __name__ == "__main__":
    main()
