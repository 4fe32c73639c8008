"""Planning diagnostics and episode returns through SB3's ``Logger`` (TensorBoard, CSV, stdout, W&B).

Two ways in, matching the package's two ways of use:

* :class:`PlanLogger`, a Gymnasium wrapper around a :class:`~residual_mppi_gym.ResidualMPPIWrapper`
  env: it reads every step's ``info["plan"]`` and the step's basic and add-on rewards;
* :class:`PlanLogCallback`, a callback for SB3's ``evaluate_policy(policy, env, callback=...)``
  with a :class:`~residual_mppi_gym.ResidualMPPIPolicy`: it reads the policy's
  ``planner.last_info``, one row per env of the ``VecEnv``.

Both write the same keys, as SB3 writes its own (``rollout/ep_rew_mean``, ...):

=============================== =================================================================
``plan/planning_ms``            wall time of the plan (the mean over the steps since the last dump)
``plan/effective_sample_size``  ``1/Σ_k w_k²``
``plan/valid_fraction``         share of samples whose rollout stayed finite
``plan/fallback``               share of steps that executed the prior's action (no valid sample)
``plan/action_change``          mean ``|executed − prior's|`` over the action dimensions
``plan/spread/<term>``          each score term's spread over the samples (``addon``, ``log_prob``, ...)
``plan/inert``                  share of inert steps (wrapper only: ``info["inert"]``)
``plan/control_cost_dominates`` share of such steps (wrapper only)
``episode/basic_return``        the env's own return of the episode that just ended
``episode/addon_return``        its add-on return (where the step reports ``info["addon_reward"]``)
``episode/total_return``        ``ω·basic + add-on`` (ω: the wrapper's ``basic_weight``)
``episode/length``              its steps
=============================== =================================================================

The step values are averaged (``Logger.record_mean``) and written every ``log_every`` steps and at
every episode's end, with the number of steps so far as TensorBoard's step.

Example:
    >>> import gymnasium as gym, tempfile
    >>> from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
    >>> from residual_mppi_gym.assets import load_prior
    >>> from residual_mppi_gym.dynamics import PendulumDynamics
    >>> from residual_mppi_gym.rewards.pendulum import torque_penalty
    >>> from residual_mppi_gym.wrappers import PlanLogger
    >>> config = MPPIConfig(horizon=3, samples=32, noise_std=0.5, temperature=1.0, prior_weight=0.5)
    >>> env = ResidualMPPIWrapper(gym.make("Pendulum-v1", max_episode_steps=5), load_prior("pendulum_sac"),
    ...                           torque_penalty(2.0), PendulumDynamics(), config=config)
    >>> folder = tempfile.mkdtemp()
    >>> env = PlanLogger(env, folder, formats=("csv",))
    >>> _ = env.reset(seed=0)
    >>> for _ in range(5):
    ...     *_, info = env.step(None)
    >>> env.close()
    >>> header = open(f"{folder}/progress.csv").readline().strip().split(",")
    >>> "plan/effective_sample_size" in header and "episode/total_return" in header
    True
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, SupportsFloat

import gymnasium as gym
import numpy as np
from stable_baselines3.common.logger import Logger, configure

from residual_mppi_gym.planner.diagnostics import PlanDiagnostics
from residual_mppi_gym.utils.finite import require_finite_action

if TYPE_CHECKING:
    from residual_mppi_gym.policy import ResidualMPPIPolicy

#: The output formats a folder given as ``logger`` gets (SB3's ``configure`` names).
DEFAULT_FORMATS = ("tensorboard", "csv")


def plan_record(plan: PlanDiagnostics, executed: np.ndarray | None = None) -> dict[str, float]:
    """The ``plan/...`` values of one step.

    Args:
        plan: The step's diagnostics.
        executed: ``(m,)`` the action executed (``plan.action`` if ``None``).

    Returns:
        ``{key: value}``, every value a float (NaN where a spread had no valid sample).
    """
    action = plan.action if executed is None else np.asarray(executed, dtype=np.float64)
    record = {
        "plan/planning_ms": float(plan.planning_ms),
        "plan/effective_sample_size": float(plan.effective_sample_size),
        "plan/valid_fraction": float(plan.valid_fraction),
        "plan/fallback": float(plan.fallback),
        "plan/action_change": float(np.mean(np.abs(np.asarray(action, dtype=np.float64) - plan.prior_action))),
    }
    record.update({f"plan/spread/{name}": float(value) for name, value in plan.score_spread.items()})
    return record


def make_logger(logger: Logger | str | os.PathLike[str], formats: Sequence[str] = DEFAULT_FORMATS) -> tuple[Logger, bool]:
    """An SB3 ``Logger``: ``logger`` itself, or one writing ``formats`` into the folder ``logger``.

    Returns:
        The logger and whether it was made here (and so is closed with its user).

    Raises:
        ImportError: ``"tensorboard"`` among ``formats`` without the ``tensorboard`` package
            (the ``logging`` extra: ``pip install "residual-mppi-gym[logging]"``).
        TypeError: ``logger`` is neither a ``Logger`` nor a folder.
    """
    if isinstance(logger, Logger):
        return logger, False
    if not isinstance(logger, (str, os.PathLike)):
        raise TypeError(f"logger must be an SB3 Logger or a folder to write into, got {type(logger).__name__}")
    if "tensorboard" in formats:
        if importlib.util.find_spec("tensorboard") is None:
            raise ImportError(
                "the 'tensorboard' format needs the tensorboard package: pip install 'residual-mppi-gym[logging]' "
                "(or pass formats=('csv',))"
            )
    return configure(os.fspath(logger), list(formats)), True


class _Episodes:
    """Per-env running returns and the logger's step counter (shared by the wrapper and the callback)."""

    def __init__(self, logger: Logger, log_every: int, basic_weight: float) -> None:
        if isinstance(log_every, bool) or not isinstance(log_every, int) or log_every < 1:
            raise ValueError(f"log_every must be an int >= 1 (steps between writes), got {log_every!r}")
        self.logger, self.log_every, self.basic_weight = logger, log_every, float(basic_weight)
        self.num_steps = 0
        self.episodes = 0
        self._returns: dict[int, list[float]] = {}

    def step(self, record: Mapping[str, float], basic: float, addon: float | None, done: bool, row: int = 0) -> None:
        """Record one env step of env ``row``; write at episode ends and every ``log_every`` steps."""
        for key, value in record.items():
            self.logger.record_mean(key, value)
        self.num_steps += 1
        totals = self._returns.setdefault(row, [0.0, 0.0, 0.0])
        totals[0] += basic
        totals[1] += 0.0 if addon is None else addon
        totals[2] += 1
        if done:
            basic_return, addon_return, length = self._returns.pop(row)
            self.logger.record("episode/basic_return", basic_return)
            if addon is not None:
                self.logger.record("episode/addon_return", addon_return)
                self.logger.record("episode/total_return", self.basic_weight * basic_return + addon_return)
            self.logger.record("episode/length", int(length))
            self.episodes += 1
            self.logger.record("episode/count", self.episodes)
        if done or self.num_steps % self.log_every == 0:
            self.logger.dump(self.num_steps)


class PlanLogger(gym.Wrapper[Any, Any, Any, Any]):
    """Write each step's planning diagnostics and each episode's returns through SB3's ``Logger``.

    Wrap it around a :class:`~residual_mppi_gym.ResidualMPPIWrapper` (directly or with other
    wrappers between): ``PlanLogger(ResidualMPPIWrapper(env, ...), "runs/tb")``. View with
    ``tensorboard --logdir runs/tb``. For SB3's W&B integration, configure an SB3 ``Logger``
    the way SB3 documents it and pass it. An env spec records this wrapper without its
    arguments (a logger holds open files): ``gym.make(env.spec)`` rebuilds the env below it.

    Args:
        env: An env whose ``step`` reports ``info["plan"]``, ``info["basic_reward"]`` and
            ``info["addon_reward"]`` (a ResidualMPPIWrapper below).
        logger: An SB3 ``Logger``, or a folder to write ``formats`` into.
        formats: SB3 output formats for a folder: ``"tensorboard"``, ``"csv"``, ``"stdout"``,
            ``"json"``, ``"log"``.
        log_every: Steps between writes (step values are averaged over them); episode ends
            always write.
        basic_weight: ``ω`` of ``episode/total_return``; ``None``: the ResidualMPPIWrapper's.

    Raises:
        ValueError: (in ``step``) the env below reports no ``info["plan"]``.
    """

    def __init__(
        self,
        env: gym.Env[Any, Any],
        logger: Logger | str | os.PathLike[str],
        *,
        formats: Sequence[str] = DEFAULT_FORMATS,
        log_every: int = 100,
        basic_weight: float | None = None,
    ) -> None:
        # Not RecordConstructorArgs: a Logger holds open files, which an env spec cannot copy.
        super().__init__(env)
        if basic_weight is None:
            try:
                basic_weight = float(env.get_wrapper_attr("basic_weight"))
            except AttributeError:
                basic_weight = 1.0
        self.logger, self._owns_logger = make_logger(logger, formats)
        self._episodes = _Episodes(self.logger, log_every, basic_weight)

    @property
    def num_steps(self) -> int:
        """Steps logged so far (TensorBoard's step of the last write)."""
        return self._episodes.num_steps

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env below and log what its ``info`` says of the plan and the rewards.

        A non-finite action (``None`` passes: the planner below acts) raises ``NonFiniteActionError``.
        """
        if action is not None:
            require_finite_action(action, "the action given to PlanLogger.step")
        obs, reward, terminated, truncated, info = self.env.step(action)
        plan = info.get("plan")
        if not isinstance(plan, PlanDiagnostics):
            raise ValueError(
                "PlanLogger expected info['plan'] (a PlanDiagnostics) from the env below, got "
                f"{type(plan).__name__}: wrap a ResidualMPPIWrapper env (PlanLogger(ResidualMPPIWrapper(env, ...), ...))"
            )
        record = plan_record(plan, info.get("executed_action"))
        for flag in ("inert", "control_cost_dominates"):
            if flag in info:
                record[f"plan/{flag}"] = float(info[flag])
        basic = float(info.get("basic_reward", reward))
        addon = info.get("addon_reward")
        self._episodes.step(record, basic, None if addon is None else float(addon), bool(terminated or truncated))
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Close the env below and a logger made here (flushing its files)."""
        super().close()
        if self._owns_logger:
            self.logger.close()
            self._owns_logger = False


class PlanLogCallback:
    """A callback for SB3's ``evaluate_policy`` that logs a :class:`~residual_mppi_gym.ResidualMPPIPolicy`'s plans.

    ``evaluate_policy(policy, env, callback=PlanLogCallback(policy, "runs/tb"))``: after each
    env's step it logs that env's row of ``policy.planner.last_info`` (the plan just executed)
    and the step's reward as the basic reward; the add-on where the env reports
    ``info["addon_reward"]`` (an :class:`~residual_mppi_gym.AddonRewardWrapper` inside it).
    Call :meth:`close` (or use it as a context manager) to flush a logger made here.

    Args:
        policy: The policy ``evaluate_policy`` runs.
        logger: An SB3 ``Logger``, or a folder to write ``formats`` into.
        formats: SB3 output formats for a folder.
        log_every: Env steps (over all envs) between writes; episode ends always write.
        basic_weight: ``ω`` of ``episode/total_return``.
    """

    def __init__(
        self,
        policy: ResidualMPPIPolicy,
        logger: Logger | str | os.PathLike[str],
        *,
        formats: Sequence[str] = DEFAULT_FORMATS,
        log_every: int = 100,
        basic_weight: float = 1.0,
    ) -> None:
        self.policy = policy
        self.logger, self._owns_logger = make_logger(logger, formats)
        self._episodes = _Episodes(self.logger, log_every, basic_weight)

    @property
    def num_steps(self) -> int:
        """Env steps logged so far."""
        return self._episodes.num_steps

    def __call__(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        """What ``evaluate_policy`` calls after each env's step (its ``locals()``, ``globals()``)."""
        info = self.policy.planner.last_info
        if info is None:
            raise ValueError("PlanLogCallback: the policy has not planned yet (is it the policy evaluate_policy runs?)")
        row = int(locals_["i"])
        plan = info.row(row)
        step_info = locals_.get("info", {})
        addon = step_info.get("addon_reward")
        basic = float(step_info.get("basic_reward", locals_["reward"]))
        record = plan_record(plan)
        self._episodes.step(record, basic, None if addon is None else float(addon), bool(locals_["done"]), row=row)

    def close(self) -> None:
        """Flush and close a logger made here."""
        if self._owns_logger:
            self.logger.close()
            self._owns_logger = False

    def __enter__(self) -> PlanLogCallback:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
