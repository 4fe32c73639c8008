import warnings, traceback, sys
import numpy as np, torch, gymnasium as gym
torch.set_num_threads(1)
from stable_baselines3 import SAC, PPO
from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper, ResidualMPPIPolicy
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.tuning import TuningProblem, compare_configs
from idp_rewards import cart_target, env_reward

def make_env():
    return gym.make("InvertedDoublePendulum-v5", max_episode_steps=20)
prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=make_env())
cfg = MPPIConfig(horizon=3, samples=32, noise_std=0.1, temperature=0.1, prior_weight=0.01)

def run(label, fn):
    print(f"\n=== {label}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = fn()
            print("NO ERROR. result:", out)
        except Exception as e:
            msg = str(e)
            print(f"{type(e).__module__}.{type(e).__name__}: {msg[:700]}")
        seen = set()
        for w in caught:
            k = str(w.message)[:150]
            if k in seen: continue
            seen.add(k); print("  warning:", w.category.__name__, str(w.message)[:300])

def wrap_steps(env, n=3):
    env.reset(seed=0)
    for _ in range(n):
        *_, info = env.step(None)
    return {k: info[k] for k in ("addon_reward",) if k in info}

# (a) wrapper: add-on and model swapped
run("a wrapper swap addon<->dynamics", lambda: wrap_steps(ResidualMPPIWrapper(make_env(), prior, model, cart_target, config=cfg)))
# (a') wrapper: prior and add-on swapped
run("a' wrapper swap prior<->addon", lambda: wrap_steps(ResidualMPPIWrapper(make_env(), cart_target, prior, model, config=cfg)))
# (b) policy swap
def pol_swap():
    p = ResidualMPPIPolicy(prior, model, cart_target, config=cfg)
    return p.predict(make_env().reset(seed=0)[0])[0]
run("b policy swap addon<->dynamics", pol_swap)
# (b) tuner swap
run("b TuningProblem swap addon<->dynamics", lambda: TuningProblem(make_env, prior, model, cart_target, basic_reward=env_reward))
run("b TuningProblem swap addon<->basic_reward (both rewards)", lambda: compare_configs(TuningProblem(make_env, prior, env_reward, model, basic_reward=cart_target), {"x": cfg}, seeds=[100], episode_steps=5, progress=False).table()[:200])
# (c) wrong add-on shapes
col = lambda o, a, n: -(n[:, :1] + 0.3).abs()            # (N, 1)
scalar = lambda o, a, n: torch.tensor(-1.0)              # 0-d tensor
pyfloat = lambda o, a, n: -1.0                            # python float
numpy_out = lambda o, a, n: (-(n[:, 0] + 0.3).abs()).numpy()  # numpy
wrongN = lambda o, a, n: -(n[:2, 0] + 0.3).abs()          # (2,)
for name, fn in [("(N,1)", col), ("0-d tensor", scalar), ("python float", pyfloat), ("numpy array", numpy_out), ("(2,) wrong N", wrongN)]:
    run(f"c wrapper add-on returns {name}", lambda fn=fn: wrap_steps(ResidualMPPIWrapper(make_env(), prior, fn, model, config=cfg)))
    run(f"c policy add-on returns {name}", lambda fn=fn: ResidualMPPIPolicy(prior, fn, model, config=cfg).predict(make_env().reset(seed=0)[0])[0])
    run(f"c TuningProblem add-on returns {name}", lambda fn=fn: TuningProblem(make_env, prior, fn, model, basic_reward=env_reward))
# (d) dynamics model of another env
ip = gym.make("InvertedPendulum-v5")
other = MLPDynamics(ip.observation_space, ip.action_space, hidden=(16,))
run("d wrapper with InvertedPendulum model (4-dim obs)", lambda: wrap_steps(ResidualMPPIWrapper(make_env(), prior, cart_target, other, config=cfg)))
run("d policy with InvertedPendulum model", lambda: ResidualMPPIPolicy(prior, cart_target, other, config=cfg).predict(make_env().reset(seed=0)[0])[0])
run("d TuningProblem with InvertedPendulum model", lambda: TuningProblem(make_env, prior, cart_target, other, basic_reward=env_reward))
run("d MLPDynamics.load(idp file, env=InvertedPendulum)", lambda: MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=ip))
from residual_mppi_gym.assets import load_prior, load_dynamics
run("d wrapper with shipped halfcheetah_mlp", lambda: wrap_steps(ResidualMPPIWrapper(make_env(), prior, cart_target, load_dynamics("halfcheetah_mlp"), config=cfg)))
run("d' wrapper with pendulum_sac prior on IDP", lambda: wrap_steps(ResidualMPPIWrapper(make_env(), load_prior("pendulum_sac"), cart_target, model, config=cfg)))
# (e) discrete-action env
cp = gym.make("CartPole-v1")
ppo = PPO("MlpPolicy", cp, seed=0, device="cpu")
cp_addon = lambda o, a, n: -n[:, 0].abs()
run("e wrapper on CartPole (Discrete) with a CartPole PPO", lambda: wrap_steps(ResidualMPPIWrapper(cp, ppo, cp_addon, model, config=cfg)))
run("e policy with CartPole PPO", lambda: ResidualMPPIPolicy(ppo, cp_addon, model, config=cfg).predict(cp.reset(seed=0)[0])[0])
run("e TuningProblem on CartPole", lambda: TuningProblem(lambda: gym.make("CartPole-v1"), ppo, cp_addon, model))
from residual_mppi_gym.pipelines.learn_dynamics import learn_dynamics
run("e learn_dynamics on CartPole", lambda: learn_dynamics(gym.make("CartPole-v1"), ppo, steps=200))
run("e wrapper: IDP prior on CartPole env", lambda: wrap_steps(ResidualMPPIWrapper(gym.make("CartPole-v1"), prior, cp_addon, model, config=cfg)))
