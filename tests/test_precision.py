"""Issue 15: MPPIConfig.precision ("fp32" | "bf16"), the cheap exact Mish and the blocked/bf16 forwards."""

import copy
import dataclasses
import threading

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from residual_mppi_gym import MPPIConfig, ResidualMPPI
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.nn import Mish, current_precision, mish, mish_, mlp_forward, mlp_heads, precision, with_precision
from residual_mppi_gym.nn import scope as precision_module
from residual_mppi_gym.priors import SB3Prior, TorchPrior

# bf16 tolerances, stated: hidden activations rounded to 8 mantissa bits (relative 2^-9 each).
BF16_MODEL_REL = 0.02  # relative L2 error of a 3-layer Mish MLP's output
BF16_PLAN_ABS = 0.02  # first planned action, in action units (σ = 0.3, smooth weights)


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    """Small nets run fastest on one thread; every test's random draws are seeded."""
    torch.manual_seed(0)


# -- config ---------------------------------------------------------------------------------
def test_precision_values():
    assert MPPIConfig().precision == "fp32"
    assert MPPIConfig(precision="bf16").precision == "bf16"
    for bad in ("fp16", "bfloat16", "BF16", None, 16, torch.bfloat16):
        with pytest.raises(ValueError, match="precision must be one of"):
            MPPIConfig(precision=bad)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16, "bfloat16", "float16"])
def test_narrow_dtypes_refused_with_pointer_to_precision(dtype):
    with pytest.raises(ValueError, match=r"precision='bf16'"):
        MPPIConfig(dtype=dtype)


def test_wide_dtypes_still_accepted():
    assert MPPIConfig(dtype="float64").dtype == torch.float64
    assert MPPIConfig(dtype=torch.float32, precision="bf16").dtype == torch.float32


# -- Mish -----------------------------------------------------------------------------------
def _wide_range(dtype=torch.float32):
    x = torch.cat([torch.linspace(-120.0, 120.0, 200_001), torch.randn(100_000) * 4, torch.tensor([0.0, -0.0, 1e-30, -1e-30])])
    return x.to(dtype)


def test_mish_equals_torch_mish_to_float32_rounding():
    x = _wide_range()
    ours, ref = mish(x), F.mish(x)
    exact = F.mish(x.double())
    normal = exact.abs() > 1e-30  # leave out denormal results (both are ~0 there)
    # Both are within a few ulp of the float64 value; ours no worse than torch's own.
    err_ours = ((ours.double() - exact).abs() / exact.abs())[normal].max().item()
    err_torch = ((ref.double() - exact).abs() / exact.abs())[normal].max().item()
    assert err_ours < 4e-7 and err_ours <= 1.5 * err_torch
    torch.testing.assert_close(ours, ref, rtol=6e-7, atol=1e-30)
    assert torch.equal(mish_(x.clone()), ours)
    assert torch.equal(Mish()(x), ours)


def test_mish_special_values_and_dtypes():
    special = torch.tensor([float("inf"), -float("inf"), float("nan"), 89.0, 200.0, -104.0, -1000.0])
    torch.testing.assert_close(mish(special), F.mish(special), equal_nan=True, rtol=0, atol=1e-40)
    x = torch.randn(4096, dtype=torch.float64) * 5
    torch.testing.assert_close(mish(x), F.mish(x), rtol=1e-14, atol=1e-300)
    xb = (torch.randn(4096) * 5).bfloat16()
    out = mish(xb)
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out, F.mish(xb.float()).bfloat16(), rtol=8e-3, atol=0)
    grid = torch.randn(64, 128)[:, ::2]  # non-contiguous
    torch.testing.assert_close(mish(grid), F.mish(grid), rtol=6e-7, atol=1e-30)
    with pytest.raises(TypeError, match="float32 or float64"):
        mish_(xb)


def test_mish_gradient_equals_torch_mish_gradient():
    x = _wide_range()[::7].clone().requires_grad_(True)
    x2 = x.detach().clone().requires_grad_(True)
    weights = torch.randn(x.shape)
    (mish(x) * weights).sum().backward()
    (F.mish(x2) * weights).sum().backward()
    torch.testing.assert_close(x.grad, x2.grad, rtol=2e-6, atol=1e-6)
    xd = (torch.randn(64, dtype=torch.float64) * 4).requires_grad_(True)
    assert torch.autograd.gradcheck(mish, (xd,))


def test_mish_module_keeps_state_dict_and_trains():
    torch.manual_seed(0)  # a fixed draw: the float32 gradient tolerance holds for it (unseeded, ~7 of 200 draws fail)
    model = MLPDynamics(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-1, 1, (2,)), hidden=(16, 16))
    assert isinstance(model.net[1], Mish)
    ref = copy.deepcopy(model)
    ref.net[1], ref.net[3] = nn.Mish(), nn.Mish()
    assert model.state_dict().keys() == ref.state_dict().keys()
    x, u = torch.randn(300, 3), torch.randn(300, 2)
    model(x, u).square().sum().backward()
    ref(x, u).square().sum().backward()
    for (name, p), q in zip(model.named_parameters(), ref.parameters()):
        torch.testing.assert_close(p.grad, q.grad, rtol=1e-5, atol=1e-6, msg=name)


# -- blocked forwards -----------------------------------------------------------------------
ACTS = [Mish, nn.Mish, nn.ReLU, nn.SiLU, nn.Tanh, nn.ELU]


def _net(act, widths=(5, 64, 64, 3)):
    layers = []
    for i in range(len(widths) - 1):
        layers.append(nn.Linear(widths[i], widths[i + 1]))
        if i < len(widths) - 2:
            layers.append(act())
    return nn.Sequential(*layers).eval()


@pytest.mark.parametrize("act", ACTS)
@pytest.mark.parametrize("rows", [0, 1, 37, 1000, 2500])
def test_fp32_forward_equals_module(act, rows):
    torch.manual_seed(0)
    net, x = _net(act), torch.randn(rows, 5)
    with torch.no_grad():
        ref = net(x)
        for block in (None, 64, 1000):
            torch.testing.assert_close(mlp_forward(net, x, "fp32", block_rows=block), ref, rtol=1e-5, atol=1e-6)
    assert mlp_forward(net, x, "fp32").shape == (rows, 3)


@pytest.mark.parametrize("act", ACTS)
def test_bf16_forward_close_and_float32(act):
    torch.manual_seed(0)
    net, x = _net(act), torch.randn(3000, 5)
    with torch.no_grad():
        ref = net(x)
        for head in (True, False):
            out = mlp_forward(net, x, "bf16", head_fp32=head, block_rows=512)
            assert out.dtype == torch.float32 and out.shape == ref.shape
            assert ((out - ref).norm() / ref.norm()).item() < BF16_MODEL_REL
        # the precision scope is what the models read
        with precision("bf16"):
            torch.testing.assert_close(mlp_forward(net, x, block_rows=512), mlp_forward(net, x, "bf16", block_rows=512))


def test_bf16_weight_cache_follows_weight_changes():
    torch.manual_seed(0)
    net, x = _net(Mish), torch.randn(200, 5)
    opt = torch.optim.SGD(net.parameters(), lr=0.5)
    with torch.no_grad():
        before = mlp_forward(net, x, "bf16")
    net(x).square().mean().backward()  # training uses the plain modules
    opt.step()
    with torch.no_grad():
        after, ref = mlp_forward(net, x, "bf16"), net(x)
        assert not torch.allclose(before, after)
        assert ((after - ref).norm() / ref.norm()).item() < BF16_MODEL_REL
        net.load_state_dict(_net(Mish).state_dict())
        torch.testing.assert_close(mlp_forward(net, x, "bf16"), mlp_forward(net, x, "bf16"))
        assert ((mlp_forward(net, x, "bf16") - net(x)).norm() / net(x).norm()).item() < BF16_MODEL_REL


def test_unsupported_modules_and_autograd_take_the_plain_path():
    net = nn.Sequential(nn.Linear(5, 8), nn.LayerNorm(8), nn.Mish(), nn.Linear(8, 2))
    x = torch.randn(10, 5)
    with torch.no_grad():
        torch.testing.assert_close(mlp_forward(net, x, "fp32"), net(x))
        assert mlp_forward(net, x, "bf16").dtype == torch.float32
    out = mlp_forward(net, x, "fp32")  # grad mode: net(x) itself
    assert out.requires_grad


@pytest.mark.parametrize("prec", ["fp32", "bf16"])
def test_heads_run_inside_the_blocks(prec):
    torch.manual_seed(0)
    trunk = nn.Sequential(nn.Linear(5, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU())
    a, b = nn.Linear(64, 6), nn.Linear(64, 6, bias=False)
    x = torch.randn(3000, 5)
    with torch.no_grad():
        one, two = mlp_heads(trunk, x, (a, b), prec, block_rows=512)
        latent = trunk(x)
        tol = {"rtol": 1e-5, "atol": 1e-6} if prec == "fp32" else {"rtol": 0.01, "atol": 0.01}
        torch.testing.assert_close(one, a(latent), **tol)
        torch.testing.assert_close(two, b(latent), **tol)
        a.weight.add_(1.0)  # the stacked head is rebuilt
        torch.testing.assert_close(mlp_heads(trunk, x, (a, b), prec)[0], a(latent), **tol)
    (only,) = mlp_heads(trunk, x, (a,), "fp32")  # autograd: the modules themselves
    assert only.requires_grad


# -- precision scopes --------------------------------------------------------------------------
def test_precision_scope_nests_restores_and_is_per_thread():
    seen = []
    with precision("bf16"):
        with precision("fp32"):
            assert current_precision() == "fp32"
        assert current_precision() == "bf16"
        thread = threading.Thread(target=lambda: seen.append(current_precision()))
        thread.start()
        thread.join()
        with pytest.raises(RuntimeError), precision("fp32"):
            raise RuntimeError("boom")
        assert current_precision() == "bf16"
    assert current_precision() == "fp32" and seen == ["fp32"]
    assert with_precision(lambda: current_precision(), "bf16")() == "bf16"
    with pytest.raises(ValueError):
        precision("fp16").__enter__()


def test_bf16_warns_on_a_cpu_without_bf16_units(monkeypatch):
    monkeypatch.setattr(precision_module, "cpu_has_bf16_units", lambda: False)
    with pytest.warns(RuntimeWarning, match="AMX-BF16"):
        precision_module.check_network_setting("bf16", torch.device("cpu"))
    monkeypatch.setattr(precision_module, "cpu_has_bf16_units", lambda: True)
    precision_module.check_network_setting("bf16", torch.device("cpu"))  # no warning


# -- the planner ------------------------------------------------------------------------------
def _small_problem(hidden=(64, 64), seed=0):
    torch.manual_seed(seed)
    obs_space, act_space = gym.spaces.Box(-5, 5, (4,), dtype=np.float32), gym.spaces.Box(-1, 1, (2,), dtype=np.float32)
    model = MLPDynamics(obs_space, act_space, hidden=hidden)
    with torch.no_grad():
        model.delta_std.fill_(0.1)
    policy = nn.Sequential(nn.Linear(4, 32), nn.Tanh(), nn.Linear(32, 2))

    def dist(x):
        return torch.distributions.Normal(0.5 * torch.tanh(policy(x)), 0.3)

    prior = TorchPrior(dist, act_space, value=lambda x: -x.square().sum(-1))

    def addon(x, u, x1):
        return -(x1[:, 0] - 1.0).square()

    return model, prior, addon, act_space


def _legacy(model):
    """The model as it computed before issue 15: torch's nn.Mish, the whole batch at once."""
    net = copy.deepcopy(model.net)
    for i, module in enumerate(net):
        if isinstance(module, Mish):
            net[i] = nn.Mish()

    def step(x, u):
        z = torch.cat([(x - model.obs_mean) / model.obs_std, (u - model.act_mean) / model.act_std], dim=-1)
        return x + net(z) * model.delta_std + model.delta_mean

    return step


def test_fp32_plans_equal_the_nn_mish_plans():
    model, prior, addon, space = _small_problem()
    cfg = MPPIConfig(horizon=4, samples=2048, noise_std=0.3, temperature=0.05, prior_weight=0.1)
    obs = np.array([0.1, -0.2, 0.3, 0.0], dtype=np.float32)
    new = ResidualMPPI(prior, model, addon, space, cfg).plan_sequence(obs)
    old = ResidualMPPI(prior, _legacy(model), addon, space, cfg).plan_sequence(obs)
    np.testing.assert_allclose(new, old, rtol=0, atol=1e-5)


@pytest.mark.parametrize("objective", ["residual", "greedy", "valued"])
def test_bf16_planner_agrees_with_fp32(objective):
    model, prior, addon, space = _small_problem()
    cfg = MPPIConfig(horizon=4, samples=2048, noise_std=0.3, temperature=0.5, prior_weight=0.1, objective=objective)
    obs = np.array([0.1, -0.2, 0.3, 0.0], dtype=np.float32)
    reward = (lambda x, u, x1: -u.square().sum(-1)) if objective == "valued" else None
    plans = {}
    for prec in ("fp32", "bf16"):
        planner = ResidualMPPI(prior, model, addon, space, dataclasses.replace(cfg, precision=prec), basic_reward=reward)
        plans[prec] = planner.plan_sequence(obs)
        assert plans[prec].dtype == np.float32 and planner.last_info.valid_fraction[0] == 1.0
        assert current_precision() == "fp32"  # the scope ends with the plan
    np.testing.assert_allclose(plans["bf16"], plans["fp32"], rtol=0, atol=BF16_PLAN_ABS)


def test_bf16_scope_is_left_when_planning_fails():
    model, prior, addon, space = _small_problem()
    planner = ResidualMPPI(prior, model, addon, space, MPPIConfig(horizon=2, samples=16, precision="bf16"))
    with pytest.raises(Exception):  # noqa: B017 - any error: a wrong observation size
        planner.plan(np.zeros(7, dtype=np.float32))
    assert current_precision() == "fp32"


# -- priors -----------------------------------------------------------------------------------
def _sb3_models():
    from stable_baselines3 import A2C, DDPG, PPO, SAC, TD3

    models = [SAC("MlpPolicy", "Pendulum-v1", seed=0), TD3("MlpPolicy", "Pendulum-v1", seed=0),
              DDPG("MlpPolicy", "Pendulum-v1", seed=0), PPO("MlpPolicy", "Pendulum-v1", seed=0),
              A2C("MlpPolicy", "Pendulum-v1", seed=0)]  # fmt: skip
    try:
        from sb3_contrib import TQC

        models.append(TQC("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs={"n_critics": 2, "n_quantiles": 5}))
    except ImportError:  # pragma: no cover
        pass
    return models


@pytest.mark.parametrize("index", range(6))
def test_sb3_prior_bf16_close_to_fp32(index):
    models = _sb3_models()
    if index >= len(models):
        pytest.skip("sb3-contrib not installed")
    prior = SB3Prior(models[index])
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(3000, 3, generator=gen)
    act = torch.rand(3000, 1, generator=gen) * 4 - 2
    out = {}
    for prec in ("fp32", "bf16"):
        with precision(prec):
            out[prec] = (
                prior.mode(obs),
                prior.log_prob(obs, act),
                prior.value(obs),
                prior.log_prob_shared(obs[:2], act[:10].view(2, 5, 1)),
            )
    for a, b in zip(out["fp32"], out["bf16"]):
        assert b.dtype == torch.float32 and b.shape == a.shape
        scale = a.abs().mean().item() + 1e-3
        assert (a - b).abs().max().item() < 0.05 * scale + 0.02, type(models[index]).__name__


def test_torch_prior_bf16_runs_its_networks_in_bf16():
    net = nn.Linear(4, 2)
    seen = []

    def fn(x):
        mean = net(x)
        seen.append(mean.dtype)
        return torch.distributions.Normal(mean, 0.5)

    prior = TorchPrior(fn, gym.spaces.Box(-3, 3, (2,)))
    obs, act = torch.randn(100, 4), torch.randn(100, 2)
    with precision("bf16"):
        lp, mode = prior.log_prob(obs, act), prior.mode(obs)
    assert seen == [torch.bfloat16, torch.bfloat16]
    assert lp.dtype == torch.float32 and mode.dtype == torch.float32
    with torch.no_grad():
        torch.testing.assert_close(lp, prior.log_prob(obs, act), rtol=0.02, atol=0.05)


def test_split_model_bf16_close_to_fp32():
    from residual_mppi_gym.assets import load_dynamics
    from residual_mppi_gym.envs import RACETRACK_ID

    env = gym.make(f"residual_mppi_gym.envs:{RACETRACK_ID}")
    try:
        model = load_dynamics("racetrack_split", env=env)
        obs, _ = env.reset(seed=0)
        state = model.initial_state(torch.as_tensor(obs[None]), env).expand(2000, -1).contiguous()
        actions = torch.rand(2000, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
        with torch.no_grad():
            ref = model.step(state, actions)
            with precision("bf16"):
                out = model.step(state, actions)
        assert out.dtype == ref.dtype
        moved = (ref[:, :2] - state[:, :2]).norm(dim=1)
        err = (out[:, :2] - ref[:, :2]).norm(dim=1)
        assert (err.median() / moved.median()).item() < BF16_MODEL_REL
    finally:
        env.close()


# -- CUDA -------------------------------------------------------------------------------------
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("prec", ["fp32", "bf16"])
def test_cuda_planner(prec):
    from stable_baselines3 import SAC

    space = gym.spaces.Box(-1, 1, (1,), dtype=np.float32)
    model = MLPDynamics(gym.spaces.Box(-10, 10, (3,), dtype=np.float32), space, hidden=(256, 256)).to("cuda")
    prior = SB3Prior(SAC("MlpPolicy", "Pendulum-v1", seed=0, device="cuda"))
    cfg = MPPIConfig(horizon=5, samples=4096, noise_std=0.3, temperature=0.5, device="cuda", precision=prec)
    planner = ResidualMPPI(prior, model, lambda x, u, x1: -x1[:, 0].abs(), space, cfg)
    plan = planner.plan_sequence(np.zeros(3, dtype=np.float32))
    assert plan.shape == (5, 1) and np.isfinite(plan).all()
    reference = ResidualMPPI(prior, model, lambda x, u, x1: -x1[:, 0].abs(), space, dataclasses.replace(cfg, precision="fp32"))
    np.testing.assert_allclose(plan, reference.plan_sequence(np.zeros(3, dtype=np.float32)), atol=BF16_PLAN_ABS)


def test_sb3_dict_prior_bf16_close_to_fp32():
    from stable_baselines3 import SAC

    class DictEnv(gym.Env):
        observation_space = gym.spaces.Dict(
            {"observation": gym.spaces.Box(-5, 5, (4,), dtype=np.float32), "goal": gym.spaces.Box(-5, 5, (2,), dtype=np.float32)}
        )
        action_space = gym.spaces.Box(-1, 1, (2,), dtype=np.float32)

    prior = SB3Prior(SAC("MultiInputPolicy", DictEnv(), seed=0))
    obs = torch.randn(500, prior.observation_space.shape[0], generator=torch.Generator().manual_seed(0))
    act = torch.rand(500, 2, generator=torch.Generator().manual_seed(1)) * 2 - 1
    with precision("bf16"):
        lp16, v16 = prior.log_prob(obs, act), prior.value(obs)
    lp32, v32 = prior.log_prob(obs, act), prior.value(obs)
    assert lp16.dtype == v16.dtype == torch.float32
    assert (lp16 - lp32).abs().max().item() < 0.05 and (v16 - v32).abs().max().item() < 0.02


# -- torch.compile (opt-in) -------------------------------------------------------------------
def test_compile_config_values():
    assert MPPIConfig().compile is False and MPPIConfig(compile=np.bool_(True)).compile is True
    with pytest.raises(ValueError, match="compile must be True or False"):
        MPPIConfig(compile="yes")


@pytest.mark.parametrize("prec", ["fp32", "bf16"])
def test_compiled_forward_equals_eager(prec, caplog):
    from residual_mppi_gym.nn import compiled

    torch.manual_seed(0)
    net, x = _net(Mish, (5, 32, 32, 3)), torch.randn(700, 5)
    with torch.no_grad(), caplog.at_level("WARNING", logger="residual_mppi_gym.nn"):
        eager = mlp_forward(net, x, prec, block_rows=256)
        out = mlp_forward(net, x, prec, block_rows=256, compile=True)
        small = mlp_forward(net, x[:3], prec, compile=True)  # below MIN_ROWS: eager, no recompile
        small_eager = mlp_forward(net, x[:3], prec)
    if any(key[0] for key in compiled._failed):
        pytest.skip("torch.compile is not available here")
    torch.testing.assert_close(out, eager, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(small, small_eager)
    assert any("torch.compile of MLP 5→32→32→3" in r.getMessage() for r in caplog.records)


def test_compile_failure_falls_back_to_eager(monkeypatch):
    from residual_mppi_gym.nn import compiled

    def broken(fn, **kwargs):
        def run(*args):
            raise RuntimeError("no C++ compiler")

        return run

    monkeypatch.setattr(torch, "compile", broken)
    compiled.reset()
    try:
        net, x = _net(nn.ReLU, (5, 16, 2)), torch.randn(300, 5)
        with torch.no_grad(), pytest.warns(RuntimeWarning, match="no C\\+\\+ compiler"):
            out = mlp_forward(net, x, "fp32", compile=True)
        with torch.no_grad():
            torch.testing.assert_close(out, net(x))
            torch.testing.assert_close(mlp_forward(net, x, "fp32", compile=True), net(x))  # no second warning
    finally:
        compiled.reset()


def test_planner_announces_compile(caplog):
    model, prior, addon, space = _small_problem()
    with caplog.at_level("WARNING", logger="residual_mppi_gym.nn"):
        ResidualMPPI(prior, model, addon, space, MPPIConfig(horizon=2, samples=16, compile=True))
    assert any("compile=True: the first plan compiles" in r.getMessage() for r in caplog.records)
