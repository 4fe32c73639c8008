"""No NaN action reaches an env from any acting wrapper (issue 37), found by walking ``residual_mppi_gym.wrappers``.

The walk finds every ``gymnasium.Wrapper`` subclass the package defines there that acts on the env
below it (its own ``step`` or ``action``, or a ``reset`` that steps). Each must be listed in
``docs/guarantees.md`` section 1, and each must have an entry in :data:`CASES`: constructors that
drive it with a NaN or infinite action and, where it has one, a broken inner prior or model,
around an env that fails the test the moment a non-finite action reaches it. The expected result
is ``NonFiniteActionError`` (or the documented ``PriorError`` / fallback) and no non-finite action
executed.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from test_bad_inputs import CFG, PENDULUM_ACT, ActionLog, good_prior, nan_prior

import residual_mppi_gym.wrappers as wrappers_package
from residual_mppi_gym import ResidualMPPIWrapper
from residual_mppi_gym.dynamics import MLPDynamics, PendulumDynamics, TransitionDataset
from residual_mppi_gym.errors import NonFiniteActionError, PriorError
from residual_mppi_gym.rewards.pendulum import torque_penalty
from residual_mppi_gym.wrappers import (
    AddonRewardWrapper,
    ExplorationNoiseCollector,
    FlipTermination,
    OnlineDynamicsFinetuner,
    PlanLogger,
    TiltPenalty,
)
from residual_mppi_gym.wrappers.residual_sac import ResidualActionWrapper, ResidualPolicy, RQLRewardWrapper

GUARANTEES = Path(__file__).resolve().parents[1] / "docs" / "guarantees.md"
BAD_VALUES = {"nan": np.nan, "inf": np.inf, "-inf": -np.inf}


# -- the walk -----------------------------------------------------------------------------------
def _defined_in_package(cls: type, attribute: str) -> Any:
    """The ``attribute`` of the first class of ``cls``'s MRO defined in ``residual_mppi_gym`` (``None`` if none)."""
    for klass in cls.__mro__:
        if klass.__module__.startswith("residual_mppi_gym") and attribute in vars(klass):
            return vars(klass)[attribute]
    return None


def acts_on_the_env(cls: type) -> bool:
    """Whether the package gives ``cls`` a ``step`` or ``action``, or a ``reset`` that steps the env."""
    if _defined_in_package(cls, "step") is not None or _defined_in_package(cls, "action") is not None:
        return True
    reset = _defined_in_package(cls, "reset")
    return reset is not None and ".step(" in inspect.getsource(reset)


def acting_wrappers() -> dict[str, type]:
    """Every acting ``gym.Wrapper`` subclass defined in a module of ``residual_mppi_gym.wrappers``, by name."""
    found: dict[str, type] = {}
    for info in pkgutil.iter_modules(wrappers_package.__path__):
        module = importlib.import_module(f"{wrappers_package.__name__}.{info.name}")
        for name, cls in vars(module).items():
            if (
                inspect.isclass(cls)
                and issubclass(cls, gym.Wrapper)
                and cls.__module__ == module.__name__
                and acts_on_the_env(cls)
            ):
                found[name] = cls
    return found


def guarantees_table_names() -> set[str]:
    """The names in backticks in the rows of the table of ``docs/guarantees.md`` section 1 (``A.step`` gives ``A``)."""
    text = GUARANTEES.read_text()
    section = text[text.index("## 1.") : text.index("## 2.")]
    rows = [line for line in section.splitlines() if line.startswith("|")]
    names = set()
    for row in rows:
        for quoted in re.findall(r"`([^`]+)`", row):
            names.update(re.findall(r"[A-Za-z_]\w*", quoted))
    return names


def test_the_walk_finds_the_wrappers_we_know_act():
    found = acting_wrappers()
    known = {"ResidualMPPIWrapper", "ExplorationNoiseCollector", "OnlineDynamicsFinetuner", "ResidualActionWrapper"}
    assert known <= set(found), sorted(found)
    assert "TransitionWrapper" not in found  # it only remembers the observation on reset


def test_every_acting_wrapper_is_in_the_guarantees_table():
    missing = sorted(set(acting_wrappers()) - guarantees_table_names())
    assert not missing, (
        f"acting wrappers {missing} are not in docs/guarantees.md section 1's table: add a row saying what each checks"
    )


# -- the recording env --------------------------------------------------------------------------
class StrictLog(ActionLog):
    """Fails the test the moment a non-finite action reaches the env (``pytest.fail``: no ``except Exception`` hides it)."""

    def step(self, action):
        if action is None or not np.all(np.isfinite(np.asarray(action, dtype=np.float64))):
            pytest.fail(f"a non-finite action reached the env: {action!r}")
        return super().step(action)


def pendulum_log() -> StrictLog:
    return StrictLog(gym.make("Pendulum-v1"))


def ant_log() -> StrictLog:
    return StrictLog(gym.make("Ant-v5", include_cfrc_ext_in_observation=False))


class NaNPredict:
    """An SB3-style model whose sampled action is NaN."""

    def predict(self, obs, deterministic=False):
        return np.full(1, np.nan, np.float32), None


def nan_dynamics(x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """A model that predicts NaN states: every planned sample is invalid."""
    return torch.full_like(x, float("nan"))


def planner(env: gym.Env, prior: Any = None, dynamics: Any = None) -> ResidualMPPIWrapper:
    return ResidualMPPIWrapper(
        env,
        prior if prior is not None else good_prior(),
        torque_penalty(1.0),
        dynamics if dynamics is not None else PendulumDynamics(),
        config=CFG,
    )


def finetuner(env: gym.Env) -> OnlineDynamicsFinetuner:
    space = env.observation_space
    model = MLPDynamics(space, PENDULUM_ACT, hidden=(8,))
    return OnlineDynamicsFinetuner(env, model, TransitionDataset(space, PENDULUM_ACT), every=1000)


# -- the constructors: one entry per acting wrapper ------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One way to feed an acting wrapper something non-finite.

    Attributes:
        make: ``(recording env, tmp_path) -> the wrapper`` around it.
        action: Given to ``step`` (``"bad"``: each of NaN, inf, -inf in turn; else this action).
        expected: The error raised, or ``None`` for a documented fallback (the step returns, finite).
        env: Makes the recording env.
    """

    make: Callable[[StrictLog, Path], gym.Env]
    action: Any = "bad"
    expected: type[BaseException] | tuple[type[BaseException], ...] | None = NonFiniteActionError
    env: Callable[[], StrictLog] = pendulum_log


ZERO = np.zeros(1, np.float32)
CASES: dict[str, dict[str, Case]] = {
    "AddonRewardWrapper": {"action": Case(lambda e, p: AddonRewardWrapper(e, torque_penalty(1.0)))},
    "ExplorationNoiseCollector": {
        "action": Case(lambda e, p: ExplorationNoiseCollector(e, noise_std=0.1, seed=0)),
        "nan-prior-sample": Case(lambda e, p: ExplorationNoiseCollector(e, prior=NaNPredict(), seed=0), action=None),
    },
    "OnlineDynamicsFinetuner": {
        "action": Case(lambda e, p: finetuner(e)),
        "planner-with-nan-prior-below": Case(lambda e, p: finetuner(planner(e, nan_prior())), ZERO, PriorError),
    },
    "PlanLogger": {
        "action": Case(lambda e, p: PlanLogger(planner(e), p, formats=("csv",))),
        "planner-with-nan-prior-below": Case(
            lambda e, p: PlanLogger(planner(e, nan_prior()), p, formats=("csv",)), None, PriorError
        ),
    },
    "ResidualMPPIWrapper": {
        "action": Case(lambda e, p: planner(e)),
        "nan-prior": Case(lambda e, p: planner(e, nan_prior()), ZERO, PriorError),
        "nan-model": Case(lambda e, p: planner(e, dynamics=nan_dynamics), ZERO, None),  # the nominal: the prior's mode
    },
    "ResidualActionWrapper": {
        "residual": Case(lambda e, p: ResidualActionWrapper(e, good_prior())),
        "nan-prior": Case(lambda e, p: ResidualActionWrapper(e, nan_prior()), ZERO),
    },
    "RQLRewardWrapper": {
        "action": Case(lambda e, p: RQLRewardWrapper(e, good_prior(), torque_penalty(1.0), prior_weight=0.1)),
        "under-a-residual-with-nan-prior": Case(
            lambda e, p: ResidualActionWrapper(RQLRewardWrapper(e, nan_prior(), torque_penalty(1.0), 0.1), nan_prior()), ZERO
        ),
    },
    "FlipTermination": {"action": Case(lambda e, p: FlipTermination(e), env=ant_log)},
    "TiltPenalty": {"action": Case(lambda e, p: TiltPenalty(e, weight=1.0), env=ant_log)},
}


def _params() -> list[Any]:
    params = []
    for wrapper, cases in CASES.items():
        for label, case in cases.items():
            values = BAD_VALUES.items() if isinstance(case.action, str) and case.action == "bad" else [("", case.action)]
            for value_name, value in values:
                params.append(pytest.param(wrapper, case, value, id="-".join(filter(None, (wrapper, label, value_name)))))
    return params


def test_every_acting_wrapper_has_a_constructor_entry():
    missing = sorted(set(acting_wrappers()) - set(CASES))
    assert not missing, f"acting wrappers {missing} have no entry in CASES: add constructors that feed them NaN/inf"
    for name, cases in CASES.items():
        assert any(isinstance(c.action, str) and c.action == "bad" for c in cases.values()), f"{name}: no NaN/inf action case"


@pytest.mark.parametrize(("wrapper", "case", "value"), _params())
def test_no_nonfinite_action_reaches_the_env(wrapper, case, value, tmp_path):
    log = case.env()
    env = case.make(log, tmp_path)
    env.reset(seed=0)
    action = value
    if isinstance(value, float):  # a bad value in the first entry of a valid action
        action = np.zeros(env.action_space.shape, np.float32)
        action.flat[0] = value
    if case.expected is None:  # the documented fallback: the step returns and executes a finite action
        *_, info = env.step(action)
        assert len(log.executed) == 1 and info["plan"].fallback
    else:
        with pytest.raises(case.expected):
            env.step(action)
        assert log.executed == [], f"{wrapper} executed {log.executed} before raising"
    assert log.all_finite()
    env.close()


def test_the_residual_policy_never_returns_a_nan_action():
    class Residual:
        def __init__(self, value):
            self.value = value

        def predict(self, obs, deterministic=True):
            return np.full(1, self.value, np.float32), None

    obs = np.array([1.0, 0.0, 0.0], np.float32)
    assert np.isfinite(ResidualPolicy(Residual(0.1), good_prior(), PENDULUM_ACT)(obs)).all()
    for bad in BAD_VALUES.values():
        with pytest.raises(NonFiniteActionError, match="residual"):
            ResidualPolicy(Residual(bad), good_prior(), PENDULUM_ACT)(obs)
    with pytest.raises(NonFiniteActionError, match="prior"):
        ResidualPolicy(Residual(0.0), nan_prior(), PENDULUM_ACT)(obs)


def test_the_demonstrations_of_behaviour_cloning_never_execute_a_nan_expert_action():
    from residual_mppi_gym.pipelines.demonstrations import collect_demonstrations

    class NaNExpert(NaNPredict):
        def set_random_seed(self, seed):
            pass

    log = StrictLog(gym.make("Pendulum-v1", max_episode_steps=5))
    with pytest.raises(NonFiniteActionError, match="expert's sampled action"):
        collect_demonstrations(NaNExpert(), log, 1, progress=False)
    assert log.executed == []
