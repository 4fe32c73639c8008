"""Bad input gets a clear error, and no non-finite action is ever executed (issue 13).

The first test runs a table of bad inputs, one row per fault class, and asserts the error type
and that the message names the problem. The tests after it drive every path of the package that
acts on an env (wrapper, policy, collector, fine-tuner, evaluation loop) with a broken prior, a
NaN action or NaN observations, through an env that records every action it executes.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import MLPDynamics, PendulumDynamics, TransitionDataset
from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig
from residual_mppi_gym.errors import (
    ComponentError,
    CorruptFileError,
    NonFiniteActionError,
    PriorError,
    ResidualMPPIWarning,
    ShapeError,
    SpaceMismatchError,
    UnsupportedSpaceError,
)
from residual_mppi_gym.eval.episodes import run_episode
from residual_mppi_gym.priors import TorchPrior
from residual_mppi_gym.rewards.pendulum import torque_penalty
from residual_mppi_gym.tuning import TuningProblem, compare_configs
from residual_mppi_gym.wrappers import ExplorationNoiseCollector, OnlineDynamicsFinetuner
from residual_mppi_gym.wrappers.collect import collect

CFG = MPPIConfig(horizon=3, samples=16, noise_std=0.5, temperature=1.0, prior_weight=1.0)
PENDULUM_ACT = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
PENDULUM_OBS = gym.make("Pendulum-v1").observation_space


class ActionLog(gym.Wrapper):
    """Records every action that reaches the env, and can emit NaN observations from a given step on."""

    def __init__(self, env: gym.Env, nan_obs_from: int | None = None) -> None:
        super().__init__(env)
        self.executed: list[np.ndarray] = []
        self.nan_obs_from = nan_obs_from

    def step(self, action):
        self.executed.append(np.array(action, dtype=np.float64))
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.nan_obs_from is not None and len(self.executed) >= self.nan_obs_from:
            obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info

    def all_finite(self) -> bool:
        return all(np.all(np.isfinite(a)) for a in self.executed)


def pendulum(**kw) -> ActionLog:
    return ActionLog(gym.make("Pendulum-v1"), **kw)


def nan_prior(rows_bad=lambda x: torch.ones(x.shape[0], dtype=torch.bool)) -> TorchPrior:
    """A Gaussian prior whose mean is NaN where ``rows_bad(obs)``."""

    def dist(x):
        mean = torch.where(rows_bad(x).unsqueeze(-1), torch.tensor(float("nan"), dtype=x.dtype), -0.5 * x[:, :1])
        return torch.distributions.Normal(mean, torch.ones_like(mean))

    return TorchPrior(dist, action_space=PENDULUM_ACT)


def good_prior() -> TorchPrior:
    return TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x[:, :1], torch.ones_like(x[:, :1])), PENDULUM_ACT)


def sac_with_nan_weight() -> SAC:
    model = SAC("MlpPolicy", "Pendulum-v1", seed=0, learning_starts=0)
    with torch.no_grad():
        model.actor.mu.weight[0, 0] = float("nan")
    return model


def wrapper(prior=None, env=None, dynamics=None, **kw) -> ResidualMPPIWrapper:
    kw.setdefault("config", CFG)
    return ResidualMPPIWrapper(
        env if env is not None else pendulum(),
        prior if prior is not None else good_prior(),
        torque_penalty(1.0),
        dynamics if dynamics is not None else PendulumDynamics(),
        **kw,
    )


def _discrete_env():
    return gym.make("CartPole-v1")


class _TupleObs(gym.Env):
    observation_space = gym.spaces.Tuple((gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (1,))))
    action_space = PENDULUM_ACT


def _wrong_model_file(tmp_path):
    path = tmp_path / "junk.pt"
    path.write_bytes(b"this is not a torch file")
    return MLPDynamics.load(path)


def _other_env_model():
    cheetah = gym.make("HalfCheetah-v5")
    model = MLPDynamics(cheetah.observation_space, cheetah.action_space, hidden=(8,))
    return wrapper(dynamics=model)


def _first_step(env, action):
    env.reset(seed=0)
    return env.step(action)


# (id, callable(tmp_path), expected exception, fragments the message must contain)
BAD_INPUTS = [
    ("discrete-actions", lambda p: wrapper(env=_discrete_env()), UnsupportedSpaceError, ["Box", "Discrete"]),
    ("tuple-observations", lambda p: wrapper(env=_TupleObs()), UnsupportedSpaceError, ["Tuple", "flatten"]),
    ("config-as-dict", lambda p: wrapper(config=dict(samples=16)), TypeError, ["MPPIConfig", "dict"]),
    ("samples-zero", lambda p: MPPIConfig(samples=0), ValueError, ["samples", "integer >= 1", "0"]),
    ("samples-float", lambda p: MPPIConfig(samples=16.5), ValueError, ["samples", "16.5"]),
    ("temperature-str", lambda p: MPPIConfig(temperature="hot"), ValueError, ["temperature", "'hot'"]),
    ("temperature-nan", lambda p: MPPIConfig(temperature=float("nan")), ValueError, ["temperature", "nan"]),
    ("noise-std-negative", lambda p: MPPIConfig(noise_std=-0.1), ValueError, ["noise_std", "positive"]),
    (
        "noise-std-count",
        lambda p: wrapper(config=MPPIConfig(noise_std=(0.1, 0.2, 0.3), samples=8, horizon=2)),
        SpaceMismatchError,
        ["noise_std", "3 values", "(1)"],
    ),
    (
        "dynamics-wrong-shape",
        lambda p: wrapper(dynamics=lambda x, u: x[:, :2]),
        ShapeError,
        ["dynamics", "(N, 3)", "(2, 2)"],
    ),
    (
        "reward-wrong-shape",
        lambda p: ResidualMPPIWrapper(pendulum(), good_prior(), lambda x, u, x1: x1, PendulumDynamics(), config=CFG),
        ShapeError,
        ["addon_reward", "(2,)", "(2, 3)"],
    ),
    ("model-of-another-env", lambda p: _other_env_model(), SpaceMismatchError, ["(17,)", "(3,)", "another env"]),
    (
        "prior-of-other-actions",
        lambda p: wrapper(prior=TorchPrior(lambda x: None, gym.spaces.Box(-1, 1, (2,)))),
        SpaceMismatchError,
        ["the prior's action space is not the env's", "(1,)", "(2,)"],
    ),
    ("corrupt-model-file", _wrong_model_file, CorruptFileError, ["junk.pt", "MLPDynamics"]),
    (
        "nan-incoming-action",
        lambda p: _first_step(wrapper(), np.array([np.nan], np.float32)),
        NonFiniteActionError,
        ["incoming action", "nan"],
    ),
    (
        "nan-incoming-action-as-nominal",
        lambda p: _first_step(wrapper(nominal_from_action=True), np.array([np.nan], np.float32)),
        NonFiniteActionError,
        ["incoming action", "nan"],
    ),
    (
        "nan-prior",
        lambda p: _first_step(wrapper(prior=nan_prior()), np.zeros(1, np.float32)),
        PriorError,
        ["not finite", "row(s) [0]", "safe_action"],
    ),
    (
        "sb3-prior-nan-weight",
        lambda p: _first_step(wrapper(prior=sac_with_nan_weight()), np.zeros(1, np.float32)),
        PriorError,
        ["not finite", "row(s) [0]"],
    ),
    (
        "safe-action-out-of-bounds",
        lambda p: wrapper(safe_action=np.array([5.0], np.float32)),
        ValueError,
        ["safe_action", "bounds"],
    ),
    ("safe-action-shape", lambda p: wrapper(safe_action=np.zeros(2)), ValueError, ["safe_action", "(1,)", "(2,)"]),
    (
        "collector-nan-noise",
        lambda p: ExplorationNoiseCollector(gym.make("Pendulum-v1"), noise_std=float("nan")),
        ValueError,
        ["noise_std", "finite", "nan"],
    ),
    (
        "collector-noise-shape",
        lambda p: ExplorationNoiseCollector(gym.make("Pendulum-v1"), noise_std=[0.1, 0.2]),
        ValueError,
        ["noise_std", "(1,)"],
    ),
    (
        "collector-discrete",
        lambda p: ExplorationNoiseCollector(_discrete_env()),
        UnsupportedSpaceError,
        ["Box", "Discrete"],
    ),
    (
        "collector-nan-action",
        lambda p: _first_step(ExplorationNoiseCollector(pendulum(), noise_std=0.1), np.array([np.nan])),
        NonFiniteActionError,
        ["ExplorationNoiseCollector", "nan"],
    ),
    (
        "collect-without-policy-or-prior",
        lambda p: collect(ExplorationNoiseCollector(gym.make("Pendulum-v1")), steps=2, progress=False),
        ValueError,
        ["needs a policy"],
    ),
    (
        "finetuner-model-of-another-env",
        lambda p: OnlineDynamicsFinetuner(
            gym.make("Pendulum-v1"),
            MLPDynamics(gym.spaces.Box(-1, 1, (5,)), PENDULUM_ACT, hidden=(8,)),
            TransitionDataset(gym.make("Pendulum-v1").observation_space, PENDULUM_ACT),
        ),
        SpaceMismatchError,
        ["model to fine-tune", "(5,)", "(3,)"],
    ),
    (
        "finetuner-nan-action",
        lambda p: _first_step(
            OnlineDynamicsFinetuner(
                pendulum(),
                MLPDynamics(gym.make("Pendulum-v1").observation_space, PENDULUM_ACT, hidden=(8,)),
                TransitionDataset(gym.make("Pendulum-v1").observation_space, PENDULUM_ACT),
            ),
            np.array([np.inf]),
        ),
        NonFiniteActionError,
        ["OnlineDynamicsFinetuner", "inf"],
    ),
    (
        "planner-nan-observation",
        lambda p: ResidualMPPIPolicy(good_prior(), torque_penalty(1.0), PendulumDynamics(), config=CFG).predict(
            np.array([np.nan, 0.0, 0.0], np.float32)
        ),
        ValueError,
        ["observation", "NaN"],
    ),
    (
        "policy-model-of-another-env",
        lambda p: ResidualMPPIPolicy(
            good_prior(),
            torque_penalty(1.0),
            MLPDynamics(gym.spaces.Box(-1, 1, (5,)), PENDULUM_ACT, hidden=(8,)),
            config=CFG,
            observation_space=PENDULUM_OBS,
        ),
        SpaceMismatchError,
        ["ResidualMPPIPolicy", "shape (5,)", "(3,)", "another env"],
    ),
    (
        "policy-model-function-of-other-dimensions",  # torch's own shape error, said in the package's words
        lambda p: ResidualMPPIPolicy(
            good_prior(), torque_penalty(1.0), lambda x, u: x @ torch.ones(5, 3), config=CFG, observation_space=PENDULUM_OBS
        ),
        ShapeError,
        ["ResidualMPPIPolicy", "dynamics=", "(2, 3), (2, 1)", "Is it made for this env"],
    ),
    (
        "tuning-problem-swapped-parts-at-construction",
        lambda p: TuningProblem(lambda: gym.make("Pendulum-v1"), good_prior(), PendulumDynamics(), torque_penalty(1.0)),
        ComponentError,
        ["TuningProblem", "did you swap"],
    ),
    (
        "tuning-problem-model-of-another-env",
        lambda p: compare_configs(
            TuningProblem(
                lambda: gym.make("Pendulum-v1"),
                good_prior(),
                torque_penalty(1.0),
                MLPDynamics(gym.spaces.Box(-1, 1, (5,)), PENDULUM_ACT, hidden=(8,)),
            ),
            {"row": CFG},
            seeds=(0,),
            episode_steps=2,
            progress=False,
        ),
        SpaceMismatchError,
        ["TuningProblem", "shape (5,)", "another env"],
    ),
    (
        "evaluation-nan-action",
        lambda p: run_episode(pendulum(), lambda o: np.array([np.nan]), torque_penalty(1.0), seed=0),
        NonFiniteActionError,
        ["evaluated policy", "nan"],
    ),
]


@pytest.mark.parametrize("make, error, fragments", [row[1:] for row in BAD_INPUTS], ids=[row[0] for row in BAD_INPUTS])
def test_bad_input_gets_a_clear_error(make, error, fragments, tmp_path):
    with pytest.raises(error) as info:
        make(tmp_path)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def test_numpy_numbers_are_accepted_by_the_config():
    cfg = MPPIConfig(samples=np.int64(16), horizon=np.int32(3), noise_std=np.float32(0.5), seed=np.int64(4))
    assert (cfg.samples, cfg.horizon, cfg.seed) == (16, 3, 4)
    assert all(type(v) is int for v in (cfg.samples, cfg.horizon, cfg.seed))
    assert cfg.noise_std == (0.5,)


# -- no non-finite action is executed: every path that acts -----------------------------------
def test_wrapper_with_a_broken_prior_executes_nothing():
    env = pendulum()
    wrapped = wrapper(prior=nan_prior(), env=env)
    wrapped.reset(seed=0)
    with pytest.raises(PriorError):
        wrapped.step(np.zeros(1, np.float32))
    assert env.executed == []


def test_the_same_error_under_python_O(tmp_path):
    """Without -O torch validates distribution arguments; with -O it does not. The guarantee holds in both."""
    script = textwrap.dedent(
        """
        import gymnasium as gym, numpy as np, torch
        from stable_baselines3 import SAC
        from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
        from residual_mppi_gym.dynamics import PendulumDynamics
        from residual_mppi_gym.errors import PriorError
        from residual_mppi_gym.rewards.pendulum import torque_penalty
        model = SAC("MlpPolicy", "Pendulum-v1", seed=0)
        with torch.no_grad():
            model.actor.mu.weight[0, 0] = float("nan")
        env = ResidualMPPIWrapper(gym.make("Pendulum-v1"), model, torque_penalty(1.0), PendulumDynamics(),
                                  config=MPPIConfig(horizon=2, samples=8))
        env.reset(seed=0)
        try:
            env.step(np.zeros(1, np.float32))
        except PriorError:
            print("PriorError")
        """
    )
    for flags in ([], ["-O"]):
        out = subprocess.run([sys.executable, *flags, "-c", script], capture_output=True, text=True, timeout=120)
        assert out.stdout.strip() == "PriorError", (flags, out.stdout, out.stderr[-2000:])


def test_opt_in_safe_action_is_executed_and_reported():
    env = pendulum()
    safe = np.array([0.25], np.float32)
    wrapped = wrapper(prior=nan_prior(), env=env, safe_action=safe)
    wrapped.reset(seed=0)
    with pytest.warns(ResidualMPPIWarning, match="safe_action"):
        _, _, _, _, info = wrapped.step(np.zeros(1, np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per episode: the second step does not warn again
        _, _, _, _, info2 = wrapped.step(np.zeros(1, np.float32))
    assert info["safe_action_executed"] and info2["safe_action_executed"] and info["plan"].fallback
    np.testing.assert_array_equal(info["executed_action"], safe)
    np.testing.assert_array_equal(env.executed, [safe, safe])


def test_prior_broken_only_at_model_states_still_plans_finite_actions():
    """The prior fails away from the real observation (|θ̇| > 1 only in predicted states): the plan stays finite."""
    prior = nan_prior(lambda x: x[:, 2].abs() > 1.0)
    env = pendulum()
    wrapped = wrapper(prior=prior, env=env, dynamics=lambda x, u: torch.cat([x[:, :2], x[:, 2:] + 5.0], dim=1))
    obs, _ = wrapped.reset(seed=1)
    assert abs(obs[2]) <= 1.0
    _, _, _, _, info = wrapped.step(np.zeros(1, np.float32))
    assert env.all_finite() and len(env.executed) == 1
    assert np.all(np.isfinite(info["plan"].prior_action))


def test_policy_predict_never_returns_nan():
    bad_row = lambda x: x[:, 0] > 0.0  # noqa: E731 - row 1 below is the broken one
    batch = np.array([[-0.5, 0.1, 0.0], [0.5, 0.1, 0.0]], np.float32)
    policy = ResidualMPPIPolicy(nan_prior(bad_row), torque_penalty(1.0), PendulumDynamics(), config=CFG)
    with pytest.raises(PriorError, match=r"row\(s\) \[1\] of 2"):
        policy.predict(batch)
    safe = np.array([-0.3], np.float32)
    policy = ResidualMPPIPolicy(nan_prior(bad_row), torque_penalty(1.0), PendulumDynamics(), config=CFG, safe_action=safe)
    actions, _ = policy.predict(batch)
    assert np.all(np.isfinite(actions))
    np.testing.assert_array_equal(actions[1], safe)
    assert actions[0] != safe[0]


def test_collector_works_with_a_prior_alone_and_skips_nonfinite_transitions(pendulum_sac):
    env = pendulum(nan_obs_from=5)
    collector = ExplorationNoiseCollector(env, prior=pendulum_sac, seed=0)
    collector.reset(seed=0)
    skipped = []
    for _ in range(4):
        *_, info = collector.step(None)
        skipped.append(info["transition_skipped"])
    assert skipped == [False, False, False, False] and len(collector.dataset) == 4
    *_, info = collector.step(None)  # the env returns a NaN observation: the transition is not stored
    assert info["transition_skipped"] and collector.skipped_nonfinite == 1 and len(collector.dataset) == 4
    assert env.all_finite()
    data = collect(ExplorationNoiseCollector(gym.make("Pendulum-v1"), prior=pendulum_sac), steps=5, progress=False)
    assert len(data) == 5


def test_finetuner_skips_nonfinite_transitions_and_keeps_the_model_finite():
    space = gym.make("Pendulum-v1").observation_space
    model = MLPDynamics(space, PENDULUM_ACT, hidden=(16,))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    env = pendulum(nan_obs_from=3)
    cfg = DynamicsTrainingConfig(max_steps=5, eval_every=5, batch_size=4, horizon=1, progress=False, fit_normalization=False)
    tuner = OnlineDynamicsFinetuner(env, model, TransitionDataset(space, PENDULUM_ACT), every=4, config=cfg)
    tuner.reset(seed=0)
    infos = [tuner.step(np.zeros(1, np.float32))[-1] for _ in range(4)]
    assert [i["transition_skipped"] for i in infos] == [False, False, True, True]
    assert infos[-1]["finetune"]["skipped_nonfinite"] == 2 and tuner.stats["skipped_nonfinite"] == 2
    assert len(tuner.dataset) == 2
    assert all(bool(torch.isfinite(v).all()) for v in model.state_dict().values())
    assert any(not torch.equal(before[k], v) for k, v in model.state_dict().items())  # it did train


def test_finetuning_round_with_nonfinite_weights_is_rolled_back():
    """Offline data with a huge (finite) value makes Adam's update overflow: the round is undone."""
    space = gym.make("Pendulum-v1").observation_space
    data = TransitionDataset(space, PENDULUM_ACT)
    for i in range(8):
        obs = np.array([1.0, 0.0, 0.1 * i], np.float32)
        data.add(obs, np.zeros(1, np.float32), obs + (3e38 if i == 3 else 0.0), 0.0, False, False)
    data.end_episode()
    model = MLPDynamics(space, PENDULUM_ACT, hidden=(16,))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    cfg = DynamicsTrainingConfig(
        max_steps=3, eval_every=3, batch_size=8, horizon=1, progress=False, fit_normalization=False, learning_rate=1e30
    )
    tuner = OnlineDynamicsFinetuner(pendulum(), model, data, every=1, config=cfg)
    with pytest.warns(ResidualMPPIWarning, match="rolled back"):
        tuner.update()
    assert tuner.stats["rollbacks"] == 1 and tuner.stats["updates"] == 1
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key])
