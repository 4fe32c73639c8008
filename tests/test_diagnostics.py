"""What a plan reports about itself: each score term's spread, and the wrapper's inert / control-cost warnings."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from analytic import LinearGaussianTask

from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import PendulumDynamics
from residual_mppi_gym.errors import ResidualMPPIWarning
from residual_mppi_gym.planner import ResidualMPPICore
from residual_mppi_gym.rewards.pendulum import torque_penalty

X0 = np.array([[-0.5, 0.3], [0.4, -0.2]])  # B = 2 observations
T, K, SEED = 3, 7, 5
HYPER = dict(noise_std=0.4, temperature=0.3, prior_weight=0.7, discount=0.8, basic_weight=1.5)


def basic_reward(x, u, x1):
    """A basic reward for the analytic task: -|u|² - 0.1·|x'|²."""
    return -(u**2).sum(-1) - 0.1 * (x1**2).sum(-1)


def core(task, **kw):
    cfg = MPPIConfig(horizon=T, samples=K, seed=SEED, dtype="float64", **{**HYPER, **kw})
    prior = task.prior(value=task.terminal_value)
    low, high = task.action_space.low, task.action_space.high
    return ResidualMPPICore(prior, task.dynamics, task.addon_reward, low, high, cfg, basic_reward=basic_reward)


def hand_terms(task, cfg):
    """Every score term of every sample, ``{term: (B, K)}``, from the planner's own noise, in plain NumPy."""
    A, B, Kg, c, s = task.A, task.B, task.K, task.c, task.s
    gen = torch.Generator().manual_seed(SEED)
    eps = (torch.randn((T, len(X0), K, 1), generator=gen, dtype=torch.float64) * cfg.noise_std[0]).numpy()
    eps[:, :, 0] = 0.0  # include_nominal
    sigma2 = cfg.noise_std[0] ** 2
    terms = {name: np.zeros((len(X0), K)) for name in ("basic", "addon", "log_prob", "value", "quadratic", "abs")}
    for b, x0 in enumerate(X0):
        nominal = task.nominal(x0, T)  # (T, m): the prior's mode rolled through the model
        for k in range(K):
            x = x0.copy()
            for t in range(T):
                u = nominal[t] + eps[t, b, k]  # the bounds (±100) clip nothing
                x1 = A @ x + B @ u
                g = cfg.discount**t
                d = x1 - task.g
                terms["addon"][b, k] += g * (-0.5 * d @ task.Q @ d)
                mean = Kg @ x + c
                log_prob = float(np.sum(-0.5 * ((u - mean) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)))
                terms["log_prob"][b, k] += g * cfg.prior_weight * log_prob
                terms["basic"][b, k] += g * cfg.basic_weight * float(-(u @ u) - 0.1 * (x1 @ x1))
                terms["quadratic"][b, k] += cfg.temperature * float(nominal[t] @ eps[t, b, k]) / sigma2
                terms["abs"][b, k] += cfg.temperature * float(nominal[t] @ np.abs(eps[t, b, k])) / sigma2
                x = x1
            d = x - task.g
            terms["value"][b, k] = cfg.basic_weight * cfg.discount**T * float(-(d @ task.Q @ d))
    return terms


@pytest.mark.parametrize(
    ("objective", "control_cost", "expected"),
    [
        ("residual", "quadratic", ("addon", "log_prob", "control_cost")),
        ("residual", "abs", ("addon", "log_prob", "control_cost")),
        ("residual", "none", ("addon", "log_prob")),
        ("greedy", "quadratic", ("addon", "control_cost")),
        ("guided", "none", ("basic", "addon")),
        ("valued", "quadratic", ("basic", "addon", "value", "control_cost")),
    ],
)
def test_spreads_equal_hand_computed_values(objective, control_cost, expected):
    task = LinearGaussianTask()
    planner = core(task, objective=objective, control_cost=control_cost)
    planner.plan_batch(X0)
    info = planner.last_info
    terms = hand_terms(task, planner.config)
    terms["control_cost"] = terms[control_cost] if control_cost != "none" else 0.0
    assert tuple(info.score_spread) == expected
    for name in expected:
        np.testing.assert_allclose(info.score_spread[name], terms[name].std(axis=1), rtol=1e-9, atol=1e-12, err_msg=name)
    # The terms add up to the score: S = basic + addon + log_prob + value - control_cost.
    score = sum(terms[name] for name in expected if name != "control_cost") - terms["control_cost"]
    np.testing.assert_allclose(info.mean_score, score.mean(axis=1), rtol=1e-9)
    np.testing.assert_allclose(info.best_score, score.max(axis=1), rtol=1e-9)
    row = info.row(1)
    assert row.score_spread == {name: float(info.score_spread[name][1]) for name in expected}


def test_no_log_prob_term_without_its_weight():
    planner = core(LinearGaussianTask(), prior_weight=0.0)
    planner.plan_batch(X0)
    assert tuple(planner.last_info.score_spread) == ("addon",)


def test_spread_is_nan_when_no_sample_is_valid():
    task = LinearGaussianTask()
    cfg = MPPIConfig(horizon=2, samples=8, noise_std=0.3)
    planner = ResidualMPPICore(task.prior(), lambda x, u: x * np.nan, task.addon_reward, [-1.0], [1.0], cfg)
    planner.plan_batch(X0)
    info = planner.last_info
    assert info.fallback.all()
    assert all(np.isnan(spread).all() for spread in info.score_spread.values())


def test_the_default_control_cost_reproduces_the_prior_with_a_zero_addon():
    """With r_R = 0 the default plan is the prior's nominal; Algorithm 1's quadratic cost pulls it towards 0."""
    task = LinearGaussianTask()
    x0 = np.array([-0.5, 0.3])
    cfg = dict(horizon=T, samples=100_000, seed=0, dtype="float64", noise_std=0.5, temperature=0.5, prior_weight=1.0)
    nominal = task.nominal(x0, T)

    def plan(**kw):
        planner = ResidualMPPICore(
            task.prior(), task.dynamics, lambda x, u, x1: torch.zeros(len(x), dtype=x.dtype), [-100.0], [100.0],
            MPPIConfig(**cfg, **kw),
        )  # fmt: skip
        return planner.plan_batch(x0[None])[0].numpy()

    default = plan()
    assert MPPIConfig().control_cost == "none"
    assert np.abs(default - nominal).max() < 0.01  # the prior, up to sampling noise
    quadratic = plan(control_cost="quadratic")
    shrunk = task.optimal_mean(x0, T, prior_weight=1.0, temperature=0.5, noise_std=0.5, discount=0.9, addon_weight=0.0)
    np.testing.assert_allclose(quadratic, shrunk, atol=0.01)  # what Algorithm 1 estimates: the prior shrunk to 0
    assert np.abs(shrunk).sum() < 0.8 * np.abs(nominal).sum()


# -- the wrapper's warnings ---------------------------------------------------------------------------------
def readme_row(**kw):
    """The README's Pendulum row (the wrapper's loop): it changes the plan without warnings."""
    return MPPIConfig(**{**dict(horizon=10, samples=256, noise_std=0.5, temperature=1.0, prior_weight=0.5), **kw})


def pendulum(prior, config, **kw):
    """Pendulum-v1 under the planner, customized to pay ``2·u²`` for torque."""
    return ResidualMPPIWrapper(gym.make("Pendulum-v1"), prior, torque_penalty(2.0), PendulumDynamics(), config=config, **kw)


def run(env, steps, seed=0):
    """``steps`` steps from ``reset(seed)``; every info and every ResidualMPPIWarning issued."""
    env.reset(seed=seed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        infos = [env.step(None)[-1] for _ in range(steps)]
    return infos, [w for w in caught if issubclass(w.category, ResidualMPPIWarning)]


def test_the_old_readme_row_is_inert_on_halfcheetah():
    """The issue's known answer: T=10, K=256, σ=0.5, λ=1, ω′=1 leaves the shipped HalfCheetah prior's actions as they are."""
    from residual_mppi_gym.tasks import get_task

    task = get_task("halfcheetah")
    config = MPPIConfig(horizon=10, samples=256, noise_std=0.5, temperature=1.0, prior_weight=1.0)
    env = ResidualMPPIWrapper(task.make_env(), task.load_prior(), task.addon_reward, task.dynamics(), config=config)
    infos, caught = run(env, 14)
    assert all(info["inert"] for info in infos)
    assert all(info["plan"].effective_sample_size < 1.05 for info in infos)
    np.testing.assert_allclose(infos[-1]["executed_action"], infos[-1]["prior_action"], atol=1e-6)
    assert len(caught) == 1  # once per episode, at the 10th inert step
    message = str(caught[0].message)
    assert "kept the prior's action for 10 steps in a row" in message
    assert "lower prior_weight" in message and "log_prob" in message  # which term decides, and what to change
    spread = infos[-1]["plan"].score_spread
    assert spread["log_prob"] > 10 * spread["addon"] > 0
    _, again = run(env, 10)  # a new episode warns again
    assert len(again) == 1
    with warnings.catch_warnings(record=True) as shown:  # under Python's own filter, which shows a repeated text once
        warnings.simplefilter("default")
        for seed in (0, 1):
            env.reset(seed=seed)
            for _ in range(10):
                env.step(None)
    inert = [str(w.message) for w in shown if "kept the prior's action" in str(w.message)]
    assert len(inert) == 2 and inert[0] != inert[1]  # each names its episode: both are seen


def test_a_well_set_row_changes_the_plan_without_warnings(pendulum_sac):
    env = pendulum(pendulum_sac, readme_row())
    for seed in (0, 4):  # seed 4 swings up from the bottom, where the prior's ω′·log π decides most
        infos, caught = run(env, 40, seed=seed)
        assert caught == []
        assert not any(info["control_cost_dominates"] for info in infos)
        assert np.mean([abs(i["executed_action"] - i["prior_action"]).max() for i in infos]) > 0.02
        assert "control_cost" not in infos[0]["plan"].score_spread  # the default control_cost="none"


def test_a_dominating_control_cost_warns(pendulum_sac):
    env = pendulum(pendulum_sac, readme_row(noise_std=0.1, prior_weight=0.0, control_cost="quadratic"))
    infos, caught = run(env, 12)
    assert all(info["control_cost_dominates"] for info in infos)
    assert not any(info["inert"] for info in infos)
    assert len(caught) == 1 and "control cost" in str(caught[0].message)
    assert "control_cost='none'" in str(caught[0].message)
    spread = infos[-1]["plan"].score_spread
    assert spread["control_cost"] > spread["addon"]


def test_warn_after_sets_the_run_length_or_turns_warnings_off(pendulum_sac):
    config = readme_row(horizon=3, noise_std=0.1, prior_weight=0.0, control_cost="quadratic")

    def make(**kw):
        return pendulum(pendulum_sac, config, **kw)

    infos, caught = run(make(warn_after=None), 12)
    assert caught == [] and all(info["control_cost_dominates"] for info in infos)
    assert len(run(make(warn_after=2), 2)[1]) == 1
    assert run(make(warn_after=3), 2)[1] == []
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="warn_after"):
            make(warn_after=bad)


def test_step_none_plans_from_the_prior(pendulum_sac):
    a, b = pendulum(pendulum_sac, readme_row(horizon=3)), pendulum(pendulum_sac, readme_row(horizon=3))
    a.reset(seed=1)
    b.reset(seed=1)
    *_, info_none = a.step(None)
    *_, info_given = b.step(np.array([1.5], dtype=np.float32))  # only recorded
    assert info_none["incoming_action"] is None
    np.testing.assert_array_equal(info_none["executed_action"], info_given["executed_action"])
    assert info_none["plan"] == info_given["plan"]


def _broken_where(mask):
    """A Pendulum model that returns NaN on the rows ``mask(obs, action)`` picks, else the true next state."""
    model = PendulumDynamics()

    def dynamics(obs, action):
        nxt = model(obs, action)
        return torch.where(mask(obs, action).unsqueeze(-1), torch.full_like(nxt, math.nan), nxt)

    return dynamics


@pytest.mark.parametrize(
    ("where", "dynamics", "addon", "outcome"),
    [
        ("the model, odd rows", _broken_where(lambda x, u: torch.arange(len(u)) % 2 == 1), torque_penalty(2.0),
         "they got no weight"),
        ("the model, every row", _broken_where(lambda x, u: torch.ones_like(u[:, 0], dtype=torch.bool)), torque_penalty(2.0),
         "the plan is the prior's action"),
        ("the add-on, odd rows", PendulumDynamics(),
         lambda x, u, x1: torch.where(torch.arange(len(u)) % 2 == 1, math.nan, -2.0 * u[:, 0] ** 2), "they got no weight"),
    ],
)  # fmt: skip
def test_non_finite_samples_warn_once_per_episode_and_never_reach_the_env(pendulum_sac, where, dynamics, addon, outcome):
    """A model or reward that returns NaN on some or all samples is not silent: the share, and what was executed."""
    env = ResidualMPPIWrapper(gym.make("Pendulum-v1"), pendulum_sac, addon, dynamics, config=readme_row(horizon=3))
    for episode in (1, 2):
        infos, caught = run(env, 4)
        messages = [str(w.message) for w in caught if "non-finite rollout or score" in str(w.message)]
        assert len(messages) == 1, (where, messages)  # once per episode, at its first such step
        assert outcome in messages[0] and f"[episode {episode} of this wrapper]" in messages[0]
        share = 1.0 - infos[0]["plan"].valid_fraction
        assert 0 < share <= 1 and f"{share:.0%} of the planned samples" in messages[0]
        assert all(np.all(np.isfinite(i["executed_action"])) for i in infos)
        if outcome.startswith("the plan is"):
            assert all(i["plan"].fallback for i in infos)
            np.testing.assert_allclose(infos[0]["executed_action"], infos[0]["prior_action"], rtol=1e-6)
    quiet = ResidualMPPIWrapper(gym.make("Pendulum-v1"), pendulum_sac, addon, dynamics, config=readme_row(horizon=3),
                                warn_after=None)  # fmt: skip
    assert run(quiet, 2)[1] == []  # warn_after=None: never


def test_finite_samples_never_warn_of_non_finite_ones(pendulum_sac):
    infos, caught = run(pendulum(pendulum_sac, readme_row(horizon=3)), 6)
    assert all(i["plan"].valid_fraction == 1.0 for i in infos)
    assert not any("non-finite" in str(w.message) for w in caught)


def test_the_sb3_policy_warns_of_non_finite_samples_once_until_reset(pendulum_sac):
    """The same class through ``ResidualMPPIPolicy.predict`` (no episodes there: once, again after ``reset``)."""
    from residual_mppi_gym import ResidualMPPIPolicy

    space = gym.make("Pendulum-v1").action_space
    broken = _broken_where(lambda x, u: torch.arange(len(u)) % 2 == 1)
    policy = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), broken, action_space=space, config=readme_row(horizon=3))
    obs = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5]], dtype=np.float32)
    for _ in range(2):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            actions = [policy.predict(obs)[0] for _ in range(3)]
        messages = [str(w.message) for w in caught if "non-finite rollout or score" in str(w.message)]
        assert len(messages) == 1 and "in ResidualMPPIPolicy.predict (row 0 of 2) 50% of the planned samples" in messages[0]
        assert "they got no weight" in messages[0] and all(np.isfinite(a).all() for a in actions)
        policy.reset(0)
    fine = ResidualMPPIPolicy(pendulum_sac, torque_penalty(2.0), PendulumDynamics(), action_space=space,
                              config=readme_row(horizon=3))  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResidualMPPIWarning)
        fine.predict(obs)
