"""Hard to misuse (issue 41): the wrapper, the policy and the tuner tell a prior, a model and a reward apart.

Every swap of two among (prior, addon_reward, dynamics, basic_reward) is refused at construction, by the one shared
check (:mod:`residual_mppi_gym.components`), with an error naming the argument and the swap; the one swap no check
can see (two rewards) is kept out of reach of a positional slip by keyword-only arguments.
"""

from __future__ import annotations

import itertools

import gymnasium as gym
import pytest
import torch

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy, ResidualMPPIWrapper
from residual_mppi_gym.components import DYNAMICS, PRIOR, REWARD, check_components, kind_of
from residual_mppi_gym.dynamics import MLPDynamics, PendulumDynamics
from residual_mppi_gym.errors import ComponentError, ShapeError
from residual_mppi_gym.rewards.pendulum import torque_penalty

GUIDED = MPPIConfig(horizon=2, samples=8, noise_std=0.5, objective="guided", seed=0)
ROLES = ("prior", "addon_reward", "dynamics", "basic_reward")


def upright(obs, action, next_obs):
    """A basic reward of the states reached: ``cos θ``."""
    return next_obs[:, 0]


def components(prior):
    return {"prior": prior, "addon_reward": torque_penalty(1.0), "dynamics": PendulumDynamics(), "basic_reward": upright}


def build_wrapper(c):
    return ResidualMPPIWrapper(
        gym.make("Pendulum-v1"), c["prior"], c["addon_reward"], c["dynamics"], config=GUIDED, basic_reward=c["basic_reward"]
    )


def build_policy(c):
    return ResidualMPPIPolicy(c["prior"], c["addon_reward"], c["dynamics"], config=GUIDED, basic_reward=c["basic_reward"])


def build_tuning(c):
    from residual_mppi_gym.tuning import TuningProblem, compare_configs

    problem = TuningProblem(lambda: gym.make("Pendulum-v1"), c["prior"], c["addon_reward"], c["dynamics"],
                            basic_reward=c["basic_reward"])  # fmt: skip
    return compare_configs(problem, {"row": GUIDED}, seeds=[0], episode_steps=3, progress=False)


BUILDERS = {"wrapper": build_wrapper, "policy": build_policy, "tuning": build_tuning}
OWNERS = {"wrapper": "ResidualMPPIWrapper", "policy": "ResidualMPPIPolicy", "tuning": "TuningProblem"}
SEEN = [pair for pair in itertools.combinations(ROLES, 2) if set(pair) != {"addon_reward", "basic_reward"}]


@pytest.mark.parametrize("builder", BUILDERS)
def test_the_right_components_build(pendulum_sac, builder):
    built = BUILDERS[builder](components(pendulum_sac))
    assert built is not None


@pytest.mark.parametrize("builder", BUILDERS)
@pytest.mark.parametrize("pair", SEEN, ids="-".join)
def test_every_swap_is_refused_naming_the_argument_and_the_swap(pendulum_sac, builder, pair):
    c = components(pendulum_sac)
    first, second = pair
    c[first], c[second] = c[second], c[first]
    with pytest.raises(ComponentError) as caught:
        BUILDERS[builder](c)
    message = str(caught.value)
    assert message.startswith(f"{OWNERS[builder]}: ")
    named = message.split(": ", 1)[1].split("=", 1)[0]
    assert named in pair  # the error names one of the two swapped arguments ...
    assert f"did you swap {first} and {second}?" in message  # ... and the swap, in the constructor's order


@pytest.mark.parametrize("builder", ["wrapper", "policy"])
def test_the_swap_no_check_can_see_needs_a_keyword(pendulum_sac, builder):
    """Two rewards look alike; so ``basic_reward`` (and everything after ``dynamics``) is keyword-only."""
    c = components(pendulum_sac)
    with pytest.raises(TypeError, match="positional argument"):
        if builder == "wrapper":
            ResidualMPPIWrapper(gym.make("Pendulum-v1"), c["prior"], c["addon_reward"], c["dynamics"], GUIDED)
        else:
            ResidualMPPIPolicy(c["prior"], c["addon_reward"], c["dynamics"], None)
    from residual_mppi_gym.tuning import TuningProblem

    with pytest.raises(TypeError, match="positional argument"):
        TuningProblem(lambda: gym.make("Pendulum-v1"), c["prior"], c["addon_reward"], c["dynamics"], upright)


def test_the_policy_takes_the_wrappers_order_and_refuses_the_old_one(pendulum_sac):
    """``ResidualMPPIPolicy(prior, dynamics, addon_reward)`` was the old order: it is named, not planned with."""
    c = components(pendulum_sac)
    with pytest.raises(ComponentError, match=r"dynamics= looks like a reward.*did you swap addon_reward and dynamics\?"):
        ResidualMPPIPolicy(pendulum_sac, c["dynamics"], c["addon_reward"], config=GUIDED, basic_reward=upright)
    policy = ResidualMPPIPolicy(pendulum_sac, c["addon_reward"], c["dynamics"], config=GUIDED, basic_reward=upright)
    assert policy.addon_reward is c["addon_reward"] and policy.dynamics is c["dynamics"]


def test_a_prior_given_something_else_says_what_it_looks_like(pendulum_sac):
    model = MLPDynamics(gym.spaces.Box(-8, 8, (3,)), gym.spaces.Box(-2, 2, (1,)), hidden=(8,))
    with pytest.raises(ComponentError, match=r"prior= looks like a dynamics model.*pass each by its keyword"):
        ResidualMPPIWrapper(gym.make("Pendulum-v1"), model, torque_penalty(1.0), PendulumDynamics())
    with pytest.raises(ComponentError, match=r"prior= looks like a reward: it takes \(obs, action, next_obs\)"):
        ResidualMPPIPolicy(upright, torque_penalty(1.0), PendulumDynamics(), config=MPPIConfig(samples=8))


def test_callables_of_no_plain_arity_are_told_by_the_shape_they_return(pendulum_sac):
    """``*args`` hides the arity: the probe's output shape (a reward's ``(N,)``, a model's ``(N, n)``) tells."""
    env = gym.make("Pendulum-v1")

    def reward_like(*args):
        return args[-1][:, 0]

    def model_like(*args):
        return args[0]

    with pytest.raises(ShapeError, match=r"returned \(2,\).*one value per row, as a reward does: did you swap"):
        ResidualMPPIWrapper(env, pendulum_sac, torque_penalty(1.0), reward_like)
    with pytest.raises(ShapeError, match=r"got \(2, 3\): it returned \(N, n\) rows, as a dynamics model does; did you swap"):
        ResidualMPPIPolicy(pendulum_sac, model_like, PendulumDynamics(), config=MPPIConfig(samples=8))

    def logged(*args, **kwargs):  # a decorator's wrapper hides the reward's (obs, action, next_obs)
        return upright(*args, **kwargs)

    with pytest.raises(ComponentError, match=r"dynamics= failed when called as f\(obs, action\).*missing 1 required"):
        ResidualMPPIWrapper(env, pendulum_sac, torque_penalty(1.0), logged)


def test_a_reward_of_the_wrong_shape_is_not_called_a_swap(pendulum_sac):
    """A plain three-argument reward returning rows is a bug in the reward, not a swapped model."""
    with pytest.raises(ShapeError, match=r"addon_reward= r\(obs, action, next_obs\) must return shape \(N,\)") as caught:
        ResidualMPPIWrapper(gym.make("Pendulum-v1"), pendulum_sac, lambda x, u, x1: x1, PendulumDynamics())
    assert "swap" not in str(caught.value)


def test_not_callable_components_are_named():
    with pytest.raises(ComponentError, match=r"X: addon_reward= must be a reward .* got a float, which is not callable"):
        check_components(prior=None, addon_reward=2.0, dynamics=PendulumDynamics(), owner="X", prior_optional=True)
    with pytest.raises(ComponentError, match=r"X: dynamics= is required"):
        check_components(prior=None, addon_reward=upright, dynamics=None, owner="X", prior_optional=True)


def test_the_packages_own_rewards_and_models_are_their_kind(pendulum_sac):
    """No shipped reward, model or prior is taken for another kind (the check must never refuse a right call)."""
    from residual_mppi_gym.dynamics import EnsembleDynamics
    from residual_mppi_gym.racing.split import SplitStateDynamics
    from residual_mppi_gym.tasks import TASKS

    for task in TASKS.values():
        assert kind_of(task.addon_reward) in (REWARD, None), task.name
        assert task.basic_reward is None or kind_of(task.basic_reward) in (REWARD, None), task.name
    box = gym.spaces.Box(-1, 1, (3,))
    members = [MLPDynamics(box, gym.spaces.Box(-1, 1, (1,)), hidden=(4,)) for _ in range(2)]
    assert kind_of(EnsembleDynamics(members)) == DYNAMICS
    assert kind_of(PendulumDynamics()) == DYNAMICS
    assert kind_of(SplitStateDynamics) == DYNAMICS  # stateful: initial_state, step, observe
    assert kind_of(pendulum_sac) == PRIOR
    assert kind_of(torch.nn.Linear(3, 3)) is None  # forward(input): neither kind by its signature


def test_a_tuning_problem_refuses_the_prior_of_another_env(pendulum_sac):
    """The prior acting alone runs before any planner: its spaces are checked when the problem is made."""
    from residual_mppi_gym.errors import SpaceMismatchError
    from residual_mppi_gym.tuning import TuningProblem, compare_configs

    def still(obs, action):
        return obs

    problem = TuningProblem(lambda: gym.make("MountainCarContinuous-v0"), pendulum_sac, torque_penalty(1.0), still)
    with pytest.raises(SpaceMismatchError, match=r"TuningProblem: prior= was made for observations of shape \(3,\), .* \(2,\)"):
        compare_configs(problem, {"row": GUIDED}, seeds=[0], episode_steps=3, progress=False)
