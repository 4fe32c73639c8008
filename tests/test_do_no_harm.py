"""Do-no-harm planning: ensembles and their disagreement, termination-aware scoring, a terminal value, gating."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.dynamics import DynamicsTrainingConfig, EnsembleDynamics, MLPDynamics, TransitionDataset, train_ensemble
from residual_mppi_gym.errors import CorruptFileError, MissingComponentError, ShapeError
from residual_mppi_gym.planner import ResidualMPPICore
from residual_mppi_gym.priors import TorchPrior
from residual_mppi_gym.rewards.mujoco import HOPPER_TERMINATED

BOX3 = gym.spaces.Box(-np.inf, np.inf, (3,))
BOX1 = gym.spaces.Box(-1.0, 1.0, (1,))


def _member(seed: int, hidden: tuple[int, ...] = (16, 16)) -> MLPDynamics:
    torch.manual_seed(seed)
    return MLPDynamics(BOX3, BOX1, hidden=hidden)


# -- ensembles -------------------------------------------------------------------------------------
def test_an_ensemble_of_identical_members_is_the_single_model():
    single = _member(0)
    ensemble = EnsembleDynamics([copy.deepcopy(single) for _ in range(4)])
    x, u = torch.randn(50, 3), torch.rand(50, 1) * 2 - 1
    next_obs, disagreement = ensemble.step_with_disagreement(x, u)
    with torch.no_grad():
        expected = single(x, u)
    torch.testing.assert_close(next_obs, expected, rtol=1e-5, atol=1e-5)
    assert disagreement.abs().max().item() < 1e-5
    fixed = EnsembleDynamics([copy.deepcopy(single) for _ in range(4)], propagation="fixed")
    torch.testing.assert_close(fixed(x, u), expected, rtol=1e-5, atol=1e-5)


def test_one_batched_forward_gives_each_members_own_prediction():
    members = [_member(seed) for seed in range(3)]
    ensemble = EnsembleDynamics(members, propagation="fixed")
    x, u = torch.randn(7, 3), torch.randn(7, 1)
    every = ensemble.predict_members(x, u)
    with torch.no_grad():
        for e, member in enumerate(members):
            torch.testing.assert_close(every[e], member(x, u), rtol=1e-5, atol=1e-5)
        rows = torch.arange(7)
        torch.testing.assert_close(ensemble(x, u), every[rows % 3, rows])  # row i follows member i mod E
    _, spread = ensemble.step_with_disagreement(x, u)
    torch.testing.assert_close(EnsembleDynamics(members)(x, u), every.mean(0))
    scale = torch.stack([m.obs_std for m in members]).mean(0)
    torch.testing.assert_close(spread, (every.var(0, unbiased=False) / scale**2).mean(-1).sqrt())


def test_the_planner_plans_the_same_with_identical_members_as_with_the_single_model():
    single = _member(0)
    prior = TorchPrior(lambda x: torch.distributions.Normal(torch.zeros(x.shape[0], 1), 0.5), action_space=BOX1)
    cfg = MPPIConfig(horizon=3, samples=64, noise_std=0.3, temperature=0.1, prior_weight=0.1)
    plans = []
    for model in (single, EnsembleDynamics([copy.deepcopy(single) for _ in range(3)])):
        planner = ResidualMPPICore(prior, model, lambda x, u, x1: x1[:, 0], torch.tensor([-1.0]), torch.tensor([1.0]), cfg)
        plans.append(planner.plan_batch(torch.zeros(2, 3)))
    torch.testing.assert_close(plans[0], plans[1], rtol=1e-4, atol=1e-5)
    assert planner.last_info.disagreement is not None and float(np.max(planner.last_info.disagreement)) < 1e-5


def _linear_data(episodes: int = 20, steps: int = 50, seed: int = 0) -> TransitionDataset:
    """``x' = x + 0.1·[u, 2u, -u]`` from states near the origin (|x| ≲ 1)."""
    rng = np.random.default_rng(seed)
    data = TransitionDataset(BOX3, BOX1)
    b = np.array([0.1, 0.2, -0.1])
    for _ in range(episodes):
        x = rng.normal(0, 0.3, 3)
        for t in range(steps):
            u = rng.uniform(-1, 1, 1)
            nxt = 0.9 * x + b * u
            data.add(x, u, nxt, 0.0, False, t == steps - 1)
            x = nxt
    return data


def test_disagreement_is_near_zero_on_the_training_data_of_a_linear_system_and_grows_off_it(one_thread):
    data = _linear_data()
    config = DynamicsTrainingConfig(horizon=2, batch_size=64, max_steps=300, eval_every=100, patience=100, progress=False)
    ensemble, history = train_ensemble(data, members=4, config=config, hidden=(32, 32), activation="tanh", seed=0)
    assert len(history.members) == 4 and len({tuple(e) for e in history.episodes}) > 1  # bootstrapped: resamples differ
    arrays = data.arrays()
    x, u = torch.as_tensor(arrays["obs"]), torch.as_tensor(arrays["action"])
    _, on_data = ensemble.step_with_disagreement(x, u)
    far = []
    for scale in (3.0, 10.0, 30.0):
        _, d = ensemble.step_with_disagreement(x * scale, u)
        far.append(float(d.mean()))
    near = float(on_data.mean())
    assert near < 0.05, near  # members agree within 5% of the data's spread where the data was
    assert far[0] > 3 * near and far[1] > far[0] and far[2] > far[1], (near, far)  # and drift apart away from it
    assert ensemble.in_data_disagreement is not None and ensemble.in_data_disagreement >= near


def test_an_ensemble_file_round_trips_and_refuses_an_altered_one(tmp_path):
    ensemble = EnsembleDynamics([_member(s) for s in range(3)], propagation="fixed")
    ensemble.in_data_disagreement = 0.25
    path = tmp_path / "ensemble.pt"
    ensemble.save(path, made_by="test")
    loaded = EnsembleDynamics.load(path, BOX3, BOX1)
    x, u = torch.randn(5, 3), torch.randn(5, 1)
    torch.testing.assert_close(loaded(x, u), ensemble(x, u))
    assert loaded.propagation == "fixed" and loaded.in_data_disagreement == 0.25 and loaded.extra["made_by"] == "test"
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError):
        EnsembleDynamics.load(path)


def test_members_of_different_architectures_are_refused():
    with pytest.raises(ValueError, match="one architecture"):
        EnsembleDynamics([_member(0), _member(1, hidden=(8,))])
    with pytest.raises(ValueError, match="at least two"):
        EnsembleDynamics([_member(0)])


# -- gating and penalties --------------------------------------------------------------------------
class _Uncertain:
    """``x' = x + 0.1u`` whose disagreement is ``level`` everywhere (or ``level·|u|`` with ``by_action``)."""

    state_is_observation = True

    def __init__(self, level: float, by_action: bool = False) -> None:
        self.level, self.by_action = level, by_action

    def initial_state(self, obs, env=None):
        return obs

    def observe(self, state):
        return state

    def step(self, state, action):
        return state + 0.1 * action

    def step_with_disagreement(self, state, action):
        level = self.level * (action.abs().sum(-1) if self.by_action else torch.ones(state.shape[0]))
        return self.step(state, action), level


PRIOR = TorchPrior(lambda x: torch.distributions.Normal(-0.5 * x, 0.3), action_space=BOX1)


def _planner(dynamics, **config):
    cfg = MPPIConfig(horizon=4, samples=256, noise_std=0.3, temperature=0.1, prior_weight=0.1, **config)
    addon = lambda x, u, x1: -((x1 - 1.0) ** 2).sum(-1)  # noqa: E731 - move to x = 1
    return ResidualMPPICore(PRIOR, dynamics, addon, torch.tensor([-1.0]), torch.tensor([1.0]), cfg)


def test_gating_returns_the_priors_action_when_every_sample_is_uncertain():
    obs = torch.zeros(3, 1)
    free = _planner(_Uncertain(1.0)).plan_batch(obs)
    assert float(free[:, 0].abs().min()) > 0.05  # ungated, the add-on moves the plan off the prior's 0
    gated = _planner(_Uncertain(1.0), uncertainty_threshold=0.5)
    plan = gated.plan_batch(obs)
    torch.testing.assert_close(plan, torch.zeros_like(plan))  # the nominal: the prior's mode -0.5·x = 0, rolled
    info = gated.last_info
    assert info.gated.tolist() == [True] * 3 and info.uncertain_fraction.tolist() == [1.0] * 3
    assert info.row(0).gated and info.row(0).disagreement == pytest.approx(1.0)
    trusted = _planner(_Uncertain(1.0), uncertainty_threshold=2.0)
    torch.testing.assert_close(trusted.plan_batch(obs), free)  # below the threshold nothing changes
    assert not trusted.last_info.gated.any()


def test_samples_above_the_threshold_get_no_weight_and_a_penalty_prefers_agreement():
    obs = torch.zeros(1, 1)
    masked = _planner(_Uncertain(1.0, by_action=True), uncertainty_threshold=0.2)
    plan = masked.plan_batch(obs)
    assert float(plan.abs().max()) <= 0.2 + 1e-6  # every kept sample had |u_t| ≤ 0.2 at every step
    assert 0.0 < masked.last_info.uncertain_fraction[0] < 1.0
    free = _planner(_Uncertain(1.0, by_action=True)).plan_batch(obs)
    penalised = _planner(_Uncertain(1.0, by_action=True), uncertainty_penalty=5.0).plan_batch(obs)
    assert float(penalised[0, 0, 0]) < float(free[0, 0, 0])  # larger actions disagree more: the penalty holds back


def test_uncertainty_options_need_a_model_that_reports_disagreement():
    with pytest.raises(MissingComponentError, match="step_with_disagreement"):
        _planner(lambda x, u: x + 0.1 * u, uncertainty_threshold=1.0)
    with pytest.raises(ValueError, match="uncertainty_threshold"):
        MPPIConfig(uncertainty_threshold=0.0)


# -- terminations and a terminal value: a cliff just past the horizon --------------------------------
CLIFF = 1.0


def _cart(s, u):
    """``(x, v)``: a cart with momentum; braking from speed ``v`` takes ``~v²/2`` of distance."""
    v = s[:, 1] + 0.1 * u[:, 0]
    return torch.stack([s[:, 0] + 0.1 * v, v], -1)


def _progress(s, u, s1):
    return 10.0 * (s1[:, 0] - s[:, 0])


def _off_the_cliff(s, u, s1):
    return s1[:, 0] > CLIFF


def _prior_value(s):
    """The prior's critic: alive (10) unless its stopping point lies past the cliff."""
    stop = s[:, 0] + s[:, 1].clamp(min=0) ** 2 / 2
    return 10.0 * torch.sigmoid((CLIFF - stop) / 0.05)


CART_PRIOR = TorchPrior(
    lambda s: torch.distributions.Normal(-s[:, 1:2], 0.5), action_space=BOX1, value=_prior_value
)  # the prior brakes


def _drive(steps: int = 150, **config) -> tuple[bool, float]:
    cfg = MPPIConfig(horizon=4, samples=512, noise_std=0.5, temperature=0.05, prior_weight=0.01, **config)
    planner = ResidualMPPICore(
        CART_PRIOR, _cart, _progress, torch.tensor([-1.0]), torch.tensor([1.0]), cfg, terminated=_off_the_cliff
    )
    s = torch.zeros(1, 2)
    for _ in range(steps):
        s = _cart(s, planner.plan_batch(s)[:, 0])
        if bool(_off_the_cliff(None, None, s)[0]):
            return True, float(s[0, 0])
    return False, float(s[0, 0])


@pytest.mark.parametrize("termination", ["ignore", "stop", "mask"])
def test_the_plain_objective_drives_off_a_cliff_it_sees_too_late(termination, one_thread):
    fell, _ = _drive(termination=termination)
    assert fell  # within T = 4 steps the cliff shows only when the cart is too fast to stop


def test_the_terminal_value_stops_before_the_cliff_and_still_makes_progress(one_thread):
    fell, x = _drive(termination="stop", value_weight=1.0)
    assert not fell and 0.7 < x < CLIFF


def test_a_terminated_sample_earns_nothing_after_it_ends():
    def stay(s, u):
        return s

    def ends_at_once(s, u, s1):
        return torch.ones(s.shape[0], dtype=torch.bool)

    prior = TorchPrior(lambda s: torch.distributions.Normal(torch.zeros(s.shape[0], 1), 1.0), action_space=BOX1)
    cfg = dict(horizon=5, samples=8, noise_std=0.1, temperature=1.0, prior_weight=0.0, discount=1.0, include_nominal=True)
    scores = {}
    for mode in ("ignore", "stop"):
        planner = ResidualMPPICore(
            prior, stay, lambda s, u, s1: torch.ones(s.shape[0]), torch.tensor([-1.0]), torch.tensor([1.0]),
            MPPIConfig(termination=mode, termination_penalty=3.0, **cfg), terminated=ends_at_once,
        )  # fmt: skip
        planner.plan_batch(torch.zeros(1, 1))
        scores[mode] = float(planner.last_info.best_score[0])
    assert scores == {"ignore": 5.0, "stop": 1.0 - 3.0}  # one step's reward, then the penalty; nothing after
    assert planner.last_info.terminated_fraction[0] == 1.0 and planner.last_info.nominal_terminates[0]


def test_termination_modes_need_a_predicate_of_the_right_shape():
    with pytest.raises(MissingComponentError, match="terminated="):
        ResidualMPPICore(PRIOR, _cart, _progress, torch.tensor([-1.0]), torch.tensor([1.0]), MPPIConfig(termination="stop"))
    planner = ResidualMPPICore(
        PRIOR, lambda x, u: x, _progress, torch.tensor([-1.0]), torch.tensor([1.0]),
        MPPIConfig(horizon=2, samples=4, termination="mask"), terminated=lambda s, u, s1: s1,  # (N, 1), not (N,)
    )  # fmt: skip
    with pytest.raises(ShapeError, match=r"shape \(N,\)"):
        planner.plan_batch(torch.zeros(1, 1))
    with pytest.raises(ValueError, match="value_weight"):
        MPPIConfig(objective="valued", value_weight=1.0)


def test_the_hopper_preset_terminates_where_the_env_does():
    env = gym.make("Hopper-v5")
    obs, _ = env.reset(seed=0)
    ends = []
    for _ in range(200):
        action = np.full(3, -1.0, dtype=np.float32)  # it falls
        next_obs, _, terminated, _, _ = env.step(action)
        predicted = HOPPER_TERMINATED(torch.as_tensor(obs)[None], torch.as_tensor(action)[None], torch.as_tensor(next_obs)[None])
        ends.append((bool(predicted[0]), terminated))
        obs = next_obs
        if terminated:
            break
    env.close()
    assert ends[-1] == (True, True) and all(p == t for p, t in ends)


# -- the prior's critic as a floor, and the one-option mode ------------------------------------------
def _floor_planner(**config):
    """``x' = x + 0.3u``; the add-on pulls to x = 1, the prior (and its critic ``V = 1 − x²``) holds x = 0."""
    prior = TorchPrior(lambda x: torch.distributions.Normal(-x, 0.3), action_space=BOX1, value=lambda x: 1.0 - x[:, 0] ** 2)
    cfg = MPPIConfig(horizon=4, samples=512, noise_std=0.3, temperature=0.1, prior_weight=0.1, **config)
    addon = lambda x, u, x1: -((x1 - 1.0) ** 2).sum(-1)  # noqa: E731
    return ResidualMPPICore(prior, lambda x, u: x + 0.3 * u, addon, torch.tensor([-1.0]), torch.tensor([1.0]), cfg)


def _end_value(plan: torch.Tensor) -> float:
    """The critic's ``1 − x_T²`` where the planned sequence ends, from x = 0 (the dynamics are linear)."""
    return 1.0 - (0.3 * float(plan[0, :, 0].sum())) ** 2


def test_a_value_margin_keeps_the_plan_where_the_priors_critic_loses_at_most_that_share():
    obs = torch.zeros(1, 1)
    free = _end_value(_floor_planner().plan_batch(obs))
    assert free < 0.97  # unconstrained, the add-on takes the plan where the prior's critic loses > 3%
    for margin in (0.0, 0.01, 0.05):
        planner = _floor_planner(value_margin=margin)
        kept = _end_value(planner.plan_batch(obs))
        # the nominal ends at x = 0 (V = 1); each kept sample ends with V ≥ 1 − δ, and so does their mean (V is concave)
        assert kept >= 1.0 - margin - 1e-6, (margin, kept)
        assert 0.0 < planner.last_info.below_prior_fraction[0] < 1.0
        assert planner.last_info.row(0).below_prior_fraction == pytest.approx(float(planner.last_info.below_prior_fraction[0]))


def test_do_no_harm_is_one_option_that_needs_the_priors_critic():
    cfg = MPPIConfig(do_no_harm=True)
    assert (cfg.termination, cfg.value_margin) == ("mask", 0.01)
    assert MPPIConfig(do_no_harm=True, termination="stop", value_margin=0.2).value_margin == 0.2  # explicit settings win
    _floor_planner(do_no_harm=True).plan_batch(torch.zeros(1, 1))  # no predicate: an env that never terminates
    with pytest.raises(MissingComponentError, match="do_no_harm"):
        _planner(lambda x, u: x + 0.1 * u, do_no_harm=True)  # PRIOR has no critic
    with pytest.raises(ValueError, match="value_margin"):
        MPPIConfig(objective="full", do_no_harm=True)


def test_the_ant_preset_sees_a_flip_onto_its_back():
    from residual_mppi_gym.eval.mujoco import ant_up_z
    from residual_mppi_gym.tasks import get_task

    task = get_task("ant")
    env = task.make_env()
    env.reset(seed=0)
    base = env.unwrapped
    qpos, qvel = base.data.qpos.copy(), base.data.qvel.copy()
    flipped = qpos.copy()
    flipped[3:7] = (0.0, 1.0, 0.0, 0.0)  # rotated by π about x: on its back, torso still high
    flipped[2] = 0.6
    base.set_state(flipped, qvel)
    on_back = base._get_obs()
    base.set_state(qpos, qvel)
    upright = base._get_obs()
    env.close()
    rows = torch.as_tensor(np.stack([upright, on_back]), dtype=torch.float32)
    done = task.terminated(rows, torch.zeros(2, 8), rows)
    assert done.tolist() == [False, True] and ant_up_z(on_back) < 0 < ant_up_z(upright)
    assert bool(task.basic_reward.healthy(rows)[1])  # the env's own check calls the ant on its back healthy


def test_a_value_floor_holds_the_plan_above_it_or_no_worse_than_the_prior():
    obs = torch.zeros(1, 1)
    held = _floor_planner(value_floor=0.98)
    assert _end_value(held.plan_batch(obs)) >= 0.98 - 1e-6  # the nominal ends at V = 1, above the floor
    assert 0.0 < held.last_info.below_prior_fraction[0] < 1.0
    # a floor above every value: the nominal ends under it, so samples may not end under the nominal's V = 1
    unreachable = _floor_planner(value_floor=2.0)
    assert _end_value(unreachable.plan_batch(obs)) >= 1.0 - 1e-4
    with pytest.raises(ValueError, match="value_floor"):
        MPPIConfig(value_floor=float("nan"))


def test_an_episode_that_terminates_under_planning_is_flagged_and_warned_at_every_fall():
    from residual_mppi_gym import ResidualMPPIWrapper
    from residual_mppi_gym.errors import ResidualMPPIWarning
    from residual_mppi_gym.priors import TorchPrior as Prior

    env = gym.make("Hopper-v5")
    prior = Prior(lambda x: torch.distributions.Normal(torch.full((x.shape[0], 3), -1.0), 0.1), action_space=env.action_space)
    wrapped = ResidualMPPIWrapper(
        env, prior, lambda x, u, x1: x1[:, 0], lambda x, u: x, config=MPPIConfig(horizon=2, samples=8)
    )  # the prior falls (every joint at -1); the model is a placeholder
    wrapped.reset(seed=0)
    flags = []
    with pytest.warns(ResidualMPPIWarning, match="ended by termination") as caught:
        for _ in range(2):
            terminated = False
            while not terminated:
                _, _, terminated, truncated, info = wrapped.step(None)
                flags.append(info["terminated_under_planning"])
                assert not truncated
            wrapped.reset(seed=1)
    assert flags[-1] and sum(flags) == 2 and not any(flags[:-1][: flags.index(True)])
    falls = [str(w.message) for w in caught if "ended by termination" in str(w.message)]
    assert len(falls) == 2  # every fall, each message its own (Python's default filter shows a repeated one once)
    assert "(fall 1 in 1 episode of this wrapper)" in falls[0] and "(fall 2 in 2 episodes of this wrapper)" in falls[1]
    wrapped.close()


def test_an_ensemble_file_loads_through_the_model_file_table(tmp_path):
    from residual_mppi_gym.trust import load_model_file

    ensemble = EnsembleDynamics([_member(s) for s in range(2)])
    ensemble.save(tmp_path / "e.pt")
    loaded = load_model_file(tmp_path / "e.pt")
    assert isinstance(loaded, EnsembleDynamics) and loaded.size == 2
    x, u = torch.randn(4, 3), torch.randn(4, 1)
    torch.testing.assert_close(loaded(x, u), ensemble(x, u))


def test_the_vector_policy_takes_the_termination_predicate_too(tmp_path):
    from residual_mppi_gym import ResidualMPPIPolicy

    done = lambda x, u, x1: x1[:, 0] > 0.25  # noqa: E731
    cfg = MPPIConfig(horizon=3, samples=64, noise_std=0.3, temperature=0.1, prior_weight=0.1, termination="mask")
    addon = lambda x, u, x1: -((x1 - 1.0) ** 2).sum(-1)  # noqa: E731
    policy = ResidualMPPIPolicy(PRIOR, addon, lambda x, u: x + 0.1 * u, config=cfg, terminated=done)
    actions, _ = policy.predict(np.array([[0.0], [0.2]], dtype=np.float32))
    assert actions.shape == (2, 1) and policy.planner.last_info.terminated_fraction is not None
    with pytest.raises(MissingComponentError, match="terminated="):
        ResidualMPPIPolicy(PRIOR, addon, lambda x, u: x + 0.1 * u, config=cfg)


def test_a_bootstrap_resample_keeps_every_row_of_the_episodes_it_draws():
    from residual_mppi_gym.dynamics.ensemble import bootstrap_episodes

    data = TransitionDataset(BOX3, BOX1)
    for episode, length in enumerate((2, 30)):  # one short and one long episode: a resample can outgrow the data
        for t in range(length):
            data.add(np.full(3, episode), np.zeros(1), np.full(3, episode), 0.0, False, t == length - 1)
    for seed in range(6):
        copy, drawn = bootstrap_episodes(data, np.random.default_rng(seed))
        assert len(copy) == sum(30 if e == 1 else 2 for e in drawn)
        assert len(copy.episode_ids()) == len(drawn) == 2
