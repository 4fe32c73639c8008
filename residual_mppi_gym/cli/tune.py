"""``residual-mppi tune``: choose a planning row by short episodes (:mod:`residual_mppi_gym.tuning`).

A task preset (``--task``) brings its env, prior, model and rewards; a user env (``--env-id``) takes them by flag:
``--prior`` (a shipped prior's name or an SB3 model file), ``--addon MODULE:NAME`` (the add-on ``r_R``), ``--dynamics``
(a model file ``learn-dynamics`` wrote, a shipped model's name, or ``MODULE:NAME`` of a model class), and optionally
``--basic MODULE:NAME`` (the env's reward, batched: then the tuner maximises the full task). Importing a module the
package has not registered, loading an SB3 zip from a path, and an env id ``module:Id`` that imports a module all
run code: each needs ``--trusted`` (:mod:`residual_mppi_gym.trust`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from residual_mppi_gym.cli.common import TASK_HELP, _check_env, _error, _seed_list, _storage, _task
from residual_mppi_gym.utils import cli_args
from residual_mppi_gym.utils.cli_args import integer, integers, real_range
from residual_mppi_gym.utils.pipeline import json_object

HELP = {
    "env-id": "your own env: a Gymnasium id (Box actions); needs --prior, --addon, --dynamics",
    "env-kwargs": "with --env-id: JSON object of gym.make keywords",
    "prior": "a shipped prior's name or an SB3 model.zip / prior folder (a path needs --trusted); with --task: instead "
    "of the task's",
    "algo": "the SB3 algorithm of a bare --prior model.zip (SAC, PPO, ...)",
    "addon": "the add-on r_R(obs, action, next_obs) -> (N,): MODULE:NAME (a class is built with no arguments) or a task "
    "preset's; with --task: instead of the task's",
    "basic": "the env's own reward, batched, MODULE:NAME or a task preset's: the tuner then maximises the full task "
    "(without it, with --env-id: the add-on against the prior's log π)",
    "dynamics": "the planning model: a model.pt (or the folder learn-dynamics --out wrote), a shipped model's name, or "
    "MODULE:NAME of a model class; with --task: instead of the task's",
    "trusted": "the files and modules named are yours: allow a --prior path (SB3's unpickling loader), a MODULE:NAME the "
    "package has not registered, an --env-id module:Id (each runs code)",
}

#: The tuning problem's parts as the command line spells them (:func:`residual_mppi_gym.components.check_components`).
FLAGS = {"prior": "--prior", "addon_reward": "--addon", "dynamics": "--dynamics", "basic_reward": "--basic"}


def _untrusted(flag: str, text: str, what: str) -> Exception:
    from residual_mppi_gym.errors import UntrustedFileError

    module = text.partition(":")[0]
    return UntrustedFileError(
        f"{flag} {text!r}: importing {what} from the module {module!r} runs its code; pass --trusted if the module is "
        "yours or you trust it"
    )


def _import(flag: str, text: str, purpose: str, trusted: bool) -> Any:
    """``MODULE:NAME`` as ``flag`` names it: a registered object, or (``--trusted``) any; a class is built with no arguments."""
    from residual_mppi_gym import trust

    module, sep, name = text.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"{flag}: expected MODULE:NAME, got {text!r}")
    if not trusted and not trust.is_registered(text, purpose):
        raise _untrusted(flag, text, f"a {purpose}")
    obj = trust.import_object(text, trusted=trusted, purpose=purpose, source=flag)
    if isinstance(obj, type):
        try:
            obj = obj()
        except TypeError as exc:
            raise ValueError(f"{flag} {text!r} is a class that takes arguments ({exc}): name a function or an instance") from None
    return obj


def _reward(flag: str, text: str, trusted: bool, basic: bool) -> Any:
    """A reward ``flag`` names: a task preset's (its add-on, or with ``basic`` its basic reward) or ``MODULE:NAME``."""
    from residual_mppi_gym.tasks import TASKS
    from residual_mppi_gym.trust import REWARD

    if text in TASKS:
        reward = TASKS[text].basic_reward if basic else TASKS[text].addon_reward
        if reward is None:
            raise ValueError(f"{flag} {text}: the task has no batched basic reward")
        return reward
    if ":" not in text:
        raise ValueError(f"{flag}: expected a task preset ({', '.join(sorted(TASKS))}) or MODULE:NAME of a reward, got {text!r}")
    return _import(flag, text, REWARD, trusted)


def _dynamics(text: str, env: Any, trusted: bool) -> Any:
    """The model ``--dynamics`` names: a model file or folder (``model.pt``), a shipped model, or ``MODULE:NAME``."""
    from residual_mppi_gym import assets
    from residual_mppi_gym.errors import SpaceMismatchError
    from residual_mppi_gym.trust import DYNAMICS_CLASS, load_model_file

    path = Path(text)
    if path.is_dir():
        path = path / "model.pt"
        if not path.exists():
            raise FileNotFoundError(f"--dynamics: {text} is a folder without a model.pt (learn-dynamics --out writes one)")
    if path.is_file():
        try:
            return load_model_file(path, env=env)  # weights only: no code runs; checked against the env's spaces
        except SpaceMismatchError as exc:
            raise SpaceMismatchError(f"--dynamics {text}: {exc}") from None
    if ":" in text:
        return _import("--dynamics", text, DYNAMICS_CLASS, trusted)
    try:
        assets.dynamics_path(text)
    except FileNotFoundError as exc:
        raise FileNotFoundError(
            f"--dynamics: {text!r} is neither a model file, a folder with model.pt, MODULE:NAME of a model class, nor a "
            f"shipped model ({str(exc).partition('shipped: ')[2]})"
        ) from None
    try:
        return assets.load_dynamics(text, env=env)
    except SpaceMismatchError as exc:
        raise SpaceMismatchError(f"--dynamics {text}: {exc}") from None


def _env_factory(env_id: str, env_kwargs: dict[str, Any], trusted: bool) -> tuple[Any, tuple[int, int]]:
    """A factory of ``--env-id`` with ``--env-kwargs``, checked once (built, reset, stepped); its flat sizes."""
    import gymnasium as gym

    from residual_mppi_gym.trust import ENV_MODULES
    from residual_mppi_gym.utils.finite import require_finite_action

    module, sep, _ = env_id.rpartition(":")
    if sep and module not in ENV_MODULES and not trusted:
        raise _untrusted("--env-id", env_id, "an env")
    try:
        cli_args.registered_env_spec(env_id)
    except ImportError as exc:
        raise ValueError(f"--env-id: expected an importable module in {env_id!r}, got {exc}") from None
    except gym.error.Error as exc:
        raise ValueError(f"--env-id: expected a registered Gymnasium id, got {env_id!r} ({exc})") from None

    def make_env() -> Any:
        return gym.make(env_id, **env_kwargs)

    env = None
    try:
        env = make_env()
        env.reset(seed=0)
        env.step(require_finite_action(env.action_space.sample(), "the env check's sampled action"))
        return make_env, (gym.spaces.flatdim(env.observation_space), gym.spaces.flatdim(env.action_space))
    except (TypeError, ValueError, ArithmeticError, gym.error.Error) as exc:
        first = str(exc).splitlines()[0] if str(exc) else ""
        raise ValueError(
            f"--env-kwargs: expected gym.make keywords {env_id} accepts, got {env_kwargs!r} ({type(exc).__name__}: {first})"
        ) from None
    finally:
        if env is not None:
            env.close()


def _user_problem(args: argparse.Namespace) -> tuple[Any, str, tuple[int, int]]:
    """The :class:`~residual_mppi_gym.tuning.TuningProblem` of ``--env-id`` and its parts; its label; its sizes."""
    from residual_mppi_gym.components import check_components, check_prior_spaces, probe_components
    from residual_mppi_gym.pipelines.arguments import load_prior_argument
    from residual_mppi_gym.tuning import TuningProblem

    missing = [flag for flag in ("--prior", "--addon", "--dynamics") if getattr(args, flag[2:]) is None]
    if missing:
        raise ValueError(f"--env-id: a user env needs {', '.join(missing)} too (a --task preset brings its own)")
    make_env, dims = _env_factory(args.env_id, args.env_kwargs, args.trusted)
    env = make_env()
    try:
        prior = load_prior_argument(args.prior, trusted=args.trusted, algo=args.algo)
        addon = _reward("--addon", args.addon, args.trusted, basic=False)
        basic = None if args.basic is None else _reward("--basic", args.basic, args.trusted, basic=True)
        dynamics = _dynamics(args.dynamics, env, args.trusted)
        check_components(prior=prior, addon_reward=addon, dynamics=dynamics, basic_reward=basic, owner="", names=FLAGS)
        import gymnasium as gym
        import torch

        from residual_mppi_gym.priors.adapt import as_prior

        if isinstance(env.observation_space, gym.spaces.Box) and isinstance(env.action_space, gym.spaces.Box):
            check_prior_spaces(as_prior(prior), env.observation_space, env.action_space, owner="", names=FLAGS)
            probe_components(env.observation_space, env.action_space, dynamics, addon, torch.float32,
                             basic_reward=basic, owner="", names=FLAGS)  # fmt: skip
    finally:
        env.close()
    problem = TuningProblem(make_env, prior, addon, dynamics, basic_reward=basic)
    parts = [args.env_id, json.dumps(args.env_kwargs, sort_keys=True), args.prior, args.addon, args.dynamics, args.basic]
    digest = hashlib.sha256(json.dumps(parts).encode()).hexdigest()[:8]
    label = f"{args.env_id.rpartition(':')[2]}-{digest}"  # the default study file: one per env and parts
    return problem, label, dims


def tune_command(argv: Sequence[str] | None = None) -> int:
    """Tune a planner: σ, λ, ω′ and, under --budget-ms, K and T, on short episodes (an Optuna study).

    Of a task preset (--task), or of your own env (--env-id with --prior, --addon, --dynamics, optionally --basic).
    """
    import dataclasses

    import torch

    from residual_mppi_gym.eval.jobs import EvalSpec
    from residual_mppi_gym.tuning import SearchSpace, TuningProblem, compare_configs, parse_config_line, tune_config

    parser = argparse.ArgumentParser(prog="residual-mppi tune", description=tune_command.__doc__)
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--task", default=None, help=TASK_HELP)
    which.add_argument("--env-id", default=None, help=HELP["env-id"])
    parser.add_argument("--env-kwargs", type=json_object, default={}, help=HELP["env-kwargs"])
    for flag in ("prior", "algo", "addon", "basic", "dynamics"):
        parser.add_argument(f"--{flag}", default=None, help=HELP[flag])
    parser.add_argument("--trusted", action="store_true", help=HELP["trusted"])
    parser.add_argument(
        "--trials", type=integer(1, 100_000), default=20, help="finished trials the study should hold (default: 20)"
    )
    parser.add_argument(
        "--episode-steps", type=cli_args.episode_steps, default=200, help="length of each tuning episode (default: 200)"
    )
    parser.add_argument(
        "--seeds", type=_seed_list, default="0,1", help="reset seeds of every trial, e.g. 0,1 or 0-3 (default: 0,1)"
    )
    parser.add_argument(
        "--budget-ms", type=cli_args.positive, default=None, help="per-step planning budget, measured here; searches K, T"
    )
    parser.add_argument(
        "--samples",
        type=integers(1, cli_args.MAX_SAMPLES),
        default=None,
        help="choices of K under a budget (default: 64,...,4096)",
    )
    parser.add_argument(
        "--horizons",
        type=integers(1, cli_args.MAX_HORIZON),
        default=None,
        help="choices of T under a budget (default: 1,2,3,5,8,10,15)",
    )
    ranges = (("noise-std", "0.01..1 × the action half-width"), ("temperature", "1e-6,10"), ("prior-weight", "1e-8,10"))
    for name, default in ranges:
        parser.add_argument(
            f"--{name}-range", type=real_range(0.0), default=None, help=f"LOW,HIGH, log-uniform (default: {default})"
        )
    parser.add_argument("--auto-ranges", action="store_true", help="λ and ω′ ranges centred on the problem's own score "
                        "spreads, measured over the first seed's first planned steps at each σ of a line search on σ tried "
                        "first, and without --budget-ms T searched at the base's K·T (search_space='auto')")  # fmt: skip
    parser.add_argument(
        "--prune",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="stop a trial after a seed where its running mean is below the finished trials' median "
        "(default: on with --auto-ranges)",
    )
    parser.add_argument(
        "--time-limit",
        type=cli_args.positive,
        default=None,
        help="SECONDS: start no trial that would end past this many seconds of tuning (by the median episode time so "
        "far); rerun to go on (default: none)",
    )
    parser.add_argument("--base", default=None, help="the hand-picked row, an 'MPPIConfig(...)' line (default: the task's; "
                        "with --env-id: MPPIConfig()'s defaults)")  # fmt: skip
    parser.add_argument(
        "--base-samples", type=cli_args.samples, default=None, help="K of the hand-picked row instead (e.g. capped)"
    )
    parser.add_argument("--objective", choices=("auto", "total", "tradeoff"), default="auto", help="default: auto")
    parser.add_argument(
        "--loglik-weight", type=cli_args.non_negative, default=1.0, help="ω_trade of the tradeoff objective (default: 1)"
    )
    parser.add_argument("--storage", default=None, help="Optuna storage URL (default: sqlite:///runs/tune/<task>.db; with "
                        "--env-id: <id>-<digest of the parts named>.db)")  # fmt: skip
    parser.add_argument("--study-name", default=None, help="default: the task and a digest of the settings")
    parser.add_argument("--seed", type=cli_args.seed, default=0, help="the TPE sampler's seed (default: 0)")
    parser.add_argument(
        "--holdout-seeds", type=_seed_list, default=None, help="then compare prior, hand-picked and tuned on these seeds"
    )
    parser.add_argument(
        "--holdout-steps", type=cli_args.episode_steps, default=None, help="comparison episode length (default: --episode-steps)"
    )
    parser.add_argument(
        "--threads", type=cli_args.threads, default=1, help="torch threads (the budget is measured with them; default: 1)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    previous = torch.get_num_threads()
    try:
        if args.env_id is None:
            task = _task(args.task)
            if args.env_kwargs:
                raise ValueError("--env-kwargs: only with --env-id (a task preset's env is its own)")
            overrides = _task_overrides(args, task)
            problem: Any = TuningProblem(task, **overrides) if overrides else task
            label, default_base, basic_known = (
                task.name,
                task.config,
                task.basic_reward is not None or "basic_reward" in overrides,
            )
            dims = _check_env(EvalSpec(task.name), task, flag="--task")
        else:
            problem, label, dims = _user_problem(args)
            default_base, basic_known = None, args.basic is not None
        try:
            base = parse_config_line(args.base) if args.base else default_base
        except (ValueError, TypeError) as exc:
            raise ValueError(f"--base: {exc}") from None
        if base is None:
            from residual_mppi_gym import MPPIConfig

            base = MPPIConfig()
        if args.base_samples is not None:
            base = dataclasses.replace(base, samples=args.base_samples)
        if not basic_known:
            if args.objective == "total":
                raise ValueError("--objective total scores the env's own reward: give it batched as --basic MODULE:NAME, "
                                 "or use --objective tradeoff (the add-on against the prior's log π)")  # fmt: skip
            if base.objective in ("guided", "full", "valued"):
                raise ValueError(f"--base: objective={base.objective!r} scores the basic reward: give it as --basic MODULE:NAME")
        fields = ("samples", "horizons", "noise_std_range", "temperature_range", "prior_weight_range")
        chosen = {k.removesuffix("_range"): getattr(args, k) for k in fields if getattr(args, k) is not None}
        search_space: SearchSpace | str = SearchSpace(**chosen)
        if args.auto_ranges:
            if chosen:
                key = next(iter(chosen))
                flag = {"samples": "--samples", "horizons": "--horizons"}.get(key, f"--{key.replace('_', '-')}-range")
                raise ValueError(f"--auto-ranges: expected no other range (it sets λ's and ω′'s), got {flag}")
            search_space = "auto"
        cli_args.check_planning_memory(base.samples, base.horizon, *dims, flags="--base/--base-samples")
        if args.budget_ms is not None:
            grid = search_space if isinstance(search_space, SearchSpace) else SearchSpace()
            most = (max(grid.samples), max(grid.horizons))
            cli_args.check_planning_memory(*most, *dims, flags="--samples/--horizons")
        storage = _storage(args.storage if args.storage is not None else f"sqlite:///runs/tune/{label}.db")
        if args.threads > 0:
            torch.set_num_threads(args.threads)
        result = tune_config(
            problem,
            base_config=base,
            objective=args.objective,
            loglik_weight=args.loglik_weight,
            budget_ms=args.budget_ms,
            trials=args.trials,
            episode_steps=args.episode_steps,
            seeds=args.seeds,
            storage=storage,
            study_name=args.study_name,
            seed=args.seed,
            search_space=search_space,
            prune=args.prune,
            time_limit_s=args.time_limit,
            progress=not args.no_progress,
        )
        print(f"{'task' if args.env_id is None else 'env'}: {args.task or args.env_id}; objective: {result.objective}")
        print(f"study {result.study_name!r} in {storage}; seeds {list(result.seeds)}, {result.episode_steps}-step episodes")
        if result.budget_ms is not None:
            print(f"budget: {result.budget_ms:g} ms per planning step on this machine ({torch.get_num_threads()} torch threads)")
        print(result.table())
        hand = "over budget" if result.hand_picked_value is None else f"{result.hand_picked_value:.4g}"
        print(f"prior alone: {result.prior_value:.4g}; hand-picked (*): {hand}; best: {result.value:.4g}")
        if result.stopped is not None:
            print(result.stopped)
        print("best config:")
        print(result.config_line())
        if args.holdout_seeds:
            same = result.config == base  # the hand-picked row won: one row for both
            comparison = compare_configs(
                problem,
                {"hand-picked = tuned": base} if same else {"hand-picked": base, "tuned": result.config},
                seeds=args.holdout_seeds,
                episode_steps=args.holdout_steps or args.episode_steps,
                objective=args.objective,
                loglik_weight=args.loglik_weight,
                progress=not args.no_progress,
            )
            print(f"held-out seeds {list(comparison.seeds)}, {comparison.episode_steps}-step episodes (mean ± SE):")
            print(comparison.table())
    except (ValueError, TypeError, KeyError, FileNotFoundError, ImportError, RuntimeError, PermissionError) as exc:
        return _error("tune", _settings_in_flags(exc))  # UntrustedFileError is a PermissionError, ComponentError a TypeError
    except KeyboardInterrupt:
        print("\ninterrupted: finished trials are kept in the storage; rerun the same command to resume", file=sys.stderr)
        return 130
    finally:
        torch.set_num_threads(previous)
    return 0


#: A study's recorded settings (``tune_config``'s) and the flags that set them, for the message of a mismatch.
SETTING_FLAGS = {
    "problem": "--task/--env-id",
    "objective": "--objective/--loglik-weight",
    "episode_steps": "--episode-steps",
    "seeds": "--seeds",
    "budget_ms": "--budget-ms",
    "space": "the ranges (--*-range, --samples, --horizons)",
    "base": "--base/--base-samples",
    "prior": "--prior (its weights and observation statistics)",
    "dynamics": "--dynamics (its weights)",
    "addon_reward": "--addon",
    "basic_reward": "--basic",
    "step_addon": "the task's exact add-on",
    "terminated": "the task's termination predicate",
}


def _settings_in_flags(exc: BaseException) -> BaseException:
    """A stored study's settings mismatch names its settings by their flags; any other error as it is."""
    message = str(exc)
    if "was made with other settings (" not in message:
        return exc
    pattern = r"(?<=\()(\w+)(?=: )|(?<=; )(\w+)(?=: )"
    return ValueError(re.sub(pattern, lambda m: SETTING_FLAGS.get(m.group(0), m.group(0)), message))


def _task_overrides(args: argparse.Namespace, task: Any) -> dict[str, Any]:
    """With ``--task``: the parts given by flag instead of the preset's, checked as ``--env-id``'s are."""
    from residual_mppi_gym.components import check_components
    from residual_mppi_gym.pipelines.arguments import load_prior_argument

    overrides: dict[str, Any] = {}
    if args.prior is not None:
        overrides["prior"] = load_prior_argument(args.prior, trusted=args.trusted, algo=args.algo)
    if args.addon is not None:
        overrides["addon_reward"] = _reward("--addon", args.addon, args.trusted, basic=False)
    if args.basic is not None:
        overrides["basic_reward"] = _reward("--basic", args.basic, args.trusted, basic=True)
    if args.dynamics is not None:
        env = task.make_env()
        try:
            overrides["dynamics"] = _dynamics(args.dynamics, env, args.trusted)
        finally:
            env.close()
    if overrides:
        parts: dict[str, Any] = {"prior": None, "addon_reward": None, "dynamics": None, "basic_reward": None, **overrides}
        # the preset's own parts are right; only the ones given may be in the wrong place
        check_components(prior=parts["prior"], addon_reward=parts["addon_reward"], dynamics=parts["dynamics"],
                         basic_reward=parts["basic_reward"], owner="", names=FLAGS, required=False)  # fmt: skip
    return overrides
