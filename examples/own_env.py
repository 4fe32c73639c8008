"""The README's "Your own env in five steps" at a realistic budget, then prior vs first guess vs tuned on held-out seeds.

python examples/own_env.py                    # the budget the README's figures were measured with
python examples/own_env.py --narrow           # the same, σ, λ, ω′ searched a decade or two around the guess
python examples/own_env.py --quick            # the README block's small budget, then the held-out comparison (~1 min)
python examples/own_env.py --zero-config      # no first guess, no ranges: MPPIConfig()'s defaults, search_space="auto"
python examples/own_env.py --model my.pt      # learn the model once and save it there; later runs load it

Pendulum-v1 stands in for an env the package knows nothing about: no task preset is used, only the
shipped SAC as "your" prior, a model learned here (``learn_dynamics``), an add-on written here
(torque in one direction costs: a motor weak one way), a configuration tuned here (``tune_config``,
maximising the full task ``Σr + Σr_R`` with the env's own reward), and the tuned planner saved and
loaded back as a ``ResidualMPPIPolicy``. One torch thread.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import torch

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy
from residual_mppi_gym.assets import load_prior
from residual_mppi_gym.dynamics import DynamicsTrainingConfig, MLPDynamics
from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig, learn_dynamics
from residual_mppi_gym.tuning import SearchSpace, TuningProblem, compare_configs, parse_config_line, tune_config
from residual_mppi_gym.tuning.objective import parse_seeds


def one_way(obs, action, next_obs):
    """The add-on: positive (counter-clockwise) torque costs ``2·u²``, ``(N, 3), (N, 1), (N, 3) -> (N,)``."""
    return -2.0 * action.clamp(min=0.0).pow(2).sum(-1)


def env_reward(obs, action, next_obs):
    """Pendulum-v1's own reward, batched: ``-(θ² + 0.1·θ̇² + 0.001·u²)``, ``(N, 3), (N, 1), (N, 3) -> (N,)``."""
    theta = torch.atan2(obs[:, 1], obs[:, 0])
    return -(theta**2 + 0.1 * obs[:, 2] ** 2 + 0.001 * action.clamp(-2, 2)[:, 0] ** 2)


NARROW = SearchSpace(noise_std=(0.1, 1.0), temperature=(0.1, 10.0), prior_weight=(0.01, 10.0))
GUESS = "MPPIConfig(horizon=10, samples=256, noise_std=0.5, temperature=1.0, prior_weight=0.5)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the README block's budget")
    parser.add_argument("--steps", type=int, default=10000, help="transitions to learn the model from (with held-out)")
    parser.add_argument("--train-steps", type=int, default=3000, help="gradient steps")
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument("--episode-steps", type=int, default=200)
    parser.add_argument("--seeds", default="0-3", help="tuning seeds")
    parser.add_argument("--holdout-seeds", default="100-109")
    parser.add_argument("--guess", default=GUESS, help="the first guess, an MPPIConfig(...) line")
    parser.add_argument("--narrow", action="store_true", help="σ in 0.1-1, λ in 0.1-10, ω′ in 0.01-10")
    parser.add_argument("--zero-config", action="store_true", help="no first guess (MPPIConfig()'s defaults) and the "
                        "ranges centred on the problem's own score spreads (search_space='auto')")  # fmt: skip
    parser.add_argument("--model", type=Path, default=None, help="a model file: loaded if it exists, else learned "
                        "and saved there (MLPDynamics.save/load)")  # fmt: skip
    parser.add_argument("--compare", default=None, help="also compare this MPPIConfig(...) line on the held-out seeds "
                        "and, against the tuned row, on the tuning seeds")  # fmt: skip
    parser.add_argument("--time-limit", type=float, default=None, help="seconds of tuning (tune_config's time_limit_s; "
                        "default: 600 with --zero-config, else none)")  # fmt: skip
    args = parser.parse_args()
    if args.quick:
        args.steps, args.train_steps, args.trials, args.episode_steps, args.seeds = 1600, 300, 4, 60, "0,1"
        args.guess = "MPPIConfig(horizon=5, samples=64, noise_std=0.5, temperature=1.0, prior_weight=0.5)"
    torch.set_num_threads(1)
    started = time.time()

    def make_env() -> gym.Env:
        return gym.make("Pendulum-v1", max_episode_steps=args.episode_steps)

    prior = load_prior("pendulum_sac")  # 1. the prior
    hidden = (64, 64) if args.quick else (256, 256, 256, 256)
    training = DynamicsTrainingConfig(max_steps=args.train_steps, eval_every=max(50, args.train_steps // 12), patience=8)
    learn = LearnConfig(training, hidden=hidden)
    if args.model is not None and args.model.exists():  # 3. the model, learned before
        model = MLPDynamics.load(args.model, env=make_env())
        print(f"model loaded from {args.model}")
    else:  # 3. the model, learned now
        model, report = learn_dynamics(make_env(), prior, steps=args.steps, held_out=0.25, config=learn, addon=one_way)
        print(report.summary(), f"\n[{time.time() - started:.0f} s]")
        if args.model is not None:
            model.save(args.model)
    guess = MPPIConfig() if args.zero_config else parse_config_line(args.guess)
    problem = TuningProblem(make_env, prior, one_way, model, basic_reward=env_reward)
    tuning_started = time.time()
    limit = args.time_limit if args.time_limit is not None else 600.0 if args.zero_config else None
    result = tune_config(problem, base_config=guess, trials=args.trials, episode_steps=args.episode_steps,
                         seeds=parse_seeds(args.seeds), time_limit_s=limit,
                         search_space="auto" if args.zero_config else NARROW if args.narrow else None)  # fmt: skip  # 4.
    took = f"{time.time() - started:.0f} s; tuning {time.time() - tuning_started:.0f} s"
    print(result.table(), "\n" + result.config_line(), f"\n[{took}]", "" if result.stopped is None else result.stopped)
    if args.compare:  # the tuning seeds: did the search miss the compared row, or does it lose only held out?
        rows = {"tuned": result.config, "compared": parse_config_line(args.compare)}
        seen = compare_configs(problem, rows, seeds=parse_seeds(args.seeds), episode_steps=args.episode_steps)
        print(f"tuning seeds {args.seeds}, {args.episode_steps} steps:\n{seen.table()}")
    with tempfile.TemporaryDirectory() as folder:  # 5. the tuned planner as a policy file, loaded back
        path = ResidualMPPIPolicy(prior, one_way, model, config=result.config).save(Path(folder) / "one_way")
        policy = ResidualMPPIPolicy.load(path, one_way, env=make_env())
    configs = {"first guess": guess, "tuned": policy.planner.config}
    if args.compare:
        configs["compared"] = parse_config_line(args.compare)
    check = compare_configs(problem, configs, seeds=parse_seeds(args.holdout_seeds), episode_steps=args.episode_steps)
    print(f"held out, seeds {args.holdout_seeds}, {args.episode_steps} steps:\n{check.table()}")
    print(f"[{time.time() - started:.0f} s in all]", "" if math.isfinite(result.value) else "(no trial finished)")


if __name__ == "__main__":
    main()
