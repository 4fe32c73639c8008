"""The policies of the paper's Table 1 by name, and how each one is built for an episode.

============================  =========================================================================
method                        what acts
============================  =========================================================================
``prior``                     the prior alone, deterministically (``model.predict(obs, deterministic=True)``)
``greedy``                    MPPI around the prior's actions on ``r_R`` only
``full``                      MPPI from a zero nominal on ``ω·r + r_R`` (no prior)
``guided``                    MPPI around the prior's actions on ``ω·r + r_R``
``valued``                    guided plus ``ω·γ^T·V(x_T)`` from the prior's critic
``residual``                  Residual-MPPI: ``r_R + ω′·log π(u|x)`` around the prior (zero-shot)
``residual-fewshot``          Residual-MPPI with a model fine-tuned online first (few-shot)
``residual-sim``              Residual-MPPI planning with the true simulator (a model-error diagnostic)
``residual-safe``             Residual-MPPI in its do-no-harm mode (``MPPIConfig(do_no_harm=True)``)
``residual-warm``             Residual-MPPI sampling around its previous plan (``MPPIConfig(warm_start=True)``)
``residual-iter2``            Residual-MPPI with two updates per step, K/2 samples each (``iterations=2``)
``residual-20hz``             Residual-MPPI under a 50 ms deadline (``deadline_ms=50``: 20 Hz, HalfCheetah's rate)
``residual-sac``              Residual-SAC (RQL): the prior plus a residual trained on ``ω′·log π + r_R``
``residual-sac-long``         the same from a longer run (the paper's 200K and 4M rows side by side)
``fulltask-sac``              Fulltask-SAC: a SAC trained on ``ω·r + r_R`` from scratch
============================  =========================================================================

The trained baselines act deterministically from a run folder of
:mod:`residual_mppi_gym.pipelines.train_rl_baseline` (``EvalSpec.rl_baselines``, ``--rl-baseline
residual-sac=DIR[@STEPS]``), as the prior does; they neither plan nor use the model.

The planner methods plan with the run's model (``--dynamics``: the task's learned model or the
true simulator); ``residual-fewshot`` always with its fine-tuned model and ``residual-sim``
always with the simulator. A simulator is planned with in ``float64``, so it is exact.

Example:
    >>> [m.name for m in parse_methods("prior,residual")]
    ['prior', 'residual']
    >>> parse_methods("prior,resid")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: unknown method 'resid'; valid methods: prior, greedy, full, guided, valued, residual, ...
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch

from residual_mppi_gym.planner.config import MPPIConfig, Objective
from residual_mppi_gym.tasks.base import Task
from residual_mppi_gym.wrappers.residual_mppi import ResidualMPPIWrapper

#: Where a planner method's model comes from: the run's ``--dynamics`` choice, always the true
#: simulator, or the few-shot fine-tuned model.
ModelSource = Literal["run", "simulator", "finetuned"]
#: The trained RL baselines of the paper's Table 1 (:mod:`residual_mppi_gym.pipelines.train_rl_baseline`).
TrainedBaseline = Literal["residual", "fulltask"]
DYNAMICS_CHOICES: tuple[str, ...] = ("learned", "simulator")


@dataclass(frozen=True)
class Method:
    """One row of the results table.

    Attributes:
        name: The command-line name (``"residual"``).
        label: The row label, as the paper names it (``"Residual-MPPI"``).
        objective: The planner objective, or ``None`` for the prior acting alone.
        model: Where the planning model comes from (see :data:`ModelSource`).
        paper_key: The row of the task's paper numbers to compare with, or ``None``
            (:attr:`~residual_mppi_gym.eval.hooks.TaskReport.paper`).
        description: One line for humans.
        trained: For a trained RL baseline, which one (``"residual"``: Residual-SAC,
            ``"fulltask"``: Fulltask-SAC); it acts from its run folder. ``None``: not one.
        planner: ``MPPIConfig`` fields this method sets over the task's row, as ``(name, value)``
            pairs: ``do_no_harm`` (with the task's termination predicate; docs/do_no_harm.md),
            ``warm_start``, ``iterations``.
    """

    name: str
    label: str
    objective: Objective | None
    model: ModelSource = "run"
    paper_key: str | None = None
    description: str = ""
    trained: TrainedBaseline | None = None
    planner: tuple[tuple[str, Any], ...] = ()

    @property
    def plans(self) -> bool:
        """Whether the method plans (every method but ``prior``)."""
        return self.objective is not None

    @property
    def needs_prior(self) -> bool:
        """Whether the method uses the prior (all but ``full``, which plans from a zero nominal, and ``fulltask-sac``).

        Residual-SAC acts through the prior too, but its run folder loads the prior itself.
        """
        return self.objective != "full" and self.trained is None

    def uses_simulator(self, dynamics: str) -> bool:
        """Whether this method plans with the true simulator under the run's ``dynamics`` choice."""
        return self.model == "simulator" or (self.plans and self.model == "run" and dynamics == "simulator")

    def uses_learned_model(self, dynamics: str) -> bool:
        """Whether this method needs the task's shipped learned model under ``dynamics``."""
        return self.model == "finetuned" or (self.plans and self.model == "run" and dynamics == "learned")


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("prior", "Prior Policy", None, paper_key="prior", description="the prior acting deterministically"),
        Method("greedy", "Greedy-MPPI", "greedy", paper_key="greedy", description="MPPI on the add-on only"),
        Method("full", "Full-MPPI", "full", paper_key="full", description="MPPI on the full reward, no prior"),
        Method("guided", "Guided-MPPI", "guided", paper_key="guided", description="MPPI on the full reward, prior nominal"),
        Method("valued", "Valued-MPPI", "valued", paper_key="valued", description="guided plus the prior's critic at T"),
        Method("residual", "Residual-MPPI", "residual", paper_key="residual", description="the paper's method, zero-shot"),
        Method(
            "residual-fewshot",
            "Residual-MPPI (few-shot)",
            "residual",
            model="finetuned",
            description="the paper's method with the model fine-tuned online first",
        ),
        Method(
            "residual-sim",
            "Residual-MPPI (simulator)",
            "residual",
            model="simulator",
            description="the paper's method planning with the true simulator",
        ),
        Method(
            "residual-safe",
            "Residual-MPPI (do no harm)",
            "residual",
            description="the paper's method in its do-no-harm mode: terminations masked, the prior's critic as a floor",
            planner=(("do_no_harm", True),),
        ),
        Method(
            "residual-warm",
            "Residual-MPPI (warm start)",
            "residual",
            description="the paper's method sampling around its previous plan, shifted (importance-corrected)",
            planner=(("warm_start", True),),
        ),
        Method(
            "residual-iter2",
            "Residual-MPPI (2 iterations)",
            "residual",
            description="the paper's method with two MPPI updates per step, half the samples each",
            planner=(("iterations", 2),),
        ),
        Method(
            "residual-20hz",
            "Residual-MPPI (50 ms deadline)",
            "residual",
            description="the paper's method scoring what fits in 50 ms a step (20 Hz), the prior's plan if nothing does",
            planner=(("deadline_ms", 50.0),),
        ),
        Method(
            "residual-sac",
            "Residual-SAC",
            None,
            paper_key="residual_sac_200k",
            description="RQL's residual on the prior, trained by SAC on ω′·log π + r_R",
            trained="residual",
        ),
        Method(
            "residual-sac-long",
            "Residual-SAC (long)",
            None,
            paper_key="residual_sac_4m",
            description="Residual-SAC from the longest run trained here, beside the paper's 4M-step row",
            trained="residual",
        ),
        Method(
            "fulltask-sac",
            "Fulltask-SAC",
            None,
            paper_key="fulltask_sac",
            description="a SAC trained on the full reward ω·r + r_R",
            trained="fulltask",
        ),
    )
}

#: The method names of the trained RL baselines, each read from a run folder.
RL_BASELINES: tuple[str, ...] = tuple(name for name, m in METHODS.items() if m.trained is not None)

#: The paper's Table 1 rows, in its order.
TABLE1: tuple[str, ...] = ("prior", "greedy", "full", "guided", "valued", "residual")


def label(method: str) -> str:
    """The row label of a method (the paper's name), or the name itself if it is not registered."""
    return METHODS[method].label if method in METHODS else method


def parse_methods(methods: str | Iterable[str]) -> tuple[Method, ...]:
    """Methods from ``"a,b,c"`` or a sequence of names, in the order given, duplicates dropped.

    Raises:
        ValueError: naming the unknown methods and listing the valid ones.
    """
    names = [n.strip() for n in methods.split(",")] if isinstance(methods, str) else [str(n).strip() for n in methods]
    names = [n for n in names if n]
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        which = "method" if len(unknown) == 1 else "methods"
        raise ValueError(f"unknown {which} {', '.join(map(repr, unknown))}; valid methods: {', '.join(METHODS)}")
    if not names:
        raise ValueError(f"no method given; valid methods: {', '.join(METHODS)}")
    return tuple(METHODS[n] for n in dict.fromkeys(names))


def planner_config(
    task: Task,
    method: Method,
    *,
    samples: int | None = None,
    horizon: int | None = None,
    temperature: float | None = None,
    noise_std: float | None = None,
    prior_weight: float | None = None,
    precision: str | None = None,
    simulator: bool = False,
) -> MPPIConfig:
    """The task's planning row with ``method``'s objective, the task's ``ω`` and the run's overrides.

    Args:
        task: The task.
        method: A planning method.
        samples: ``K`` instead of the task's.
        horizon: ``T`` instead of the task's.
        temperature: ``λ`` instead of the task's.
        noise_std: ``σ`` (every action dimension) instead of the task's.
        prior_weight: ``ω′`` instead of the task's.
        precision: The network forwards' ``"fp32"`` or ``"bf16"`` instead of the task's
            (``MPPIConfig.precision``; a simulator model has no network and ignores it).
        simulator: Plan in ``float64`` (an exact simulator model).
    """
    if method.objective is None:
        raise ValueError(f"method {method.name!r} does not plan")
    overrides: dict[str, Any] = {"objective": method.objective, "basic_weight": task.basic_weight}
    overrides.update(dict(method.planner))
    given = {"samples": samples, "horizon": horizon, "temperature": temperature, "noise_std": noise_std}
    given["prior_weight"] = prior_weight
    overrides.update({k: v for k, v in given.items() if v is not None})
    if precision is not None and not simulator:
        overrides["precision"] = precision
    if simulator:
        overrides["dtype"] = torch.float64
    return dataclasses.replace(task.config, **overrides)


def build_env(
    method: Method,
    task: Task,
    env: gym.Env,
    prior: Any,
    dynamics: Any,
    config: MPPIConfig | None,
) -> gym.Env:
    """``env`` itself for ``prior``; else a :class:`ResidualMPPIWrapper` planning with ``method``'s objective.

    Args:
        method: The method.
        task: The task (add-on, basic reward and ``ω``).
        env: The episode's env.
        prior: The SB3 prior (ignored by ``full``, which needs none).
        dynamics: The planning model (ignored by ``prior``).
        config: The planner configuration (from :func:`planner_config`; ignored by ``prior``).
    """
    if not method.plans:
        return env
    return ResidualMPPIWrapper(
        env,
        prior if method.needs_prior else None,
        task.addon_reward,
        dynamics,
        config=config,
        basic_reward=task.basic_reward,
        basic_weight=task.basic_weight,
        terminated=task.terminated,
    )


def actor(method: Method, env: gym.Env, prior: Any, policy: Any = None) -> Callable[[np.ndarray], np.ndarray]:
    """``obs -> action`` given to the env's ``step``.

    The prior's deterministic action for ``prior``; a trained baseline's (``policy``, loaded
    from its run folder) for ``residual-sac`` and ``fulltask-sac``. A planner wrapper computes
    the prior's actions itself and only records the incoming one, so the planner methods get
    the centre of the action box instead of a wasted prior forward.

    Raises:
        ValueError: a trained baseline without its ``policy``.
    """
    if method.trained is not None:
        if policy is None:
            raise ValueError(f"method {method.name!r} acts with its trained policy: pass policy=")
        return lambda obs: policy.predict(obs, deterministic=True)[0]
    if not method.plans:
        return lambda obs: prior.predict(obs, deterministic=True)[0]
    space = env.action_space
    if not isinstance(space, gym.spaces.Box):  # the planner wrappers built it on a Box already
        raise TypeError(f"method {method.name!r} plans in a Box action space, got {space}")
    centre = ((space.low + space.high) / 2.0).astype(space.dtype)
    return lambda obs: centre
