import time, os, sys, warnings
import numpy as np, torch, gymnasium as gym
torch.set_num_threads(1)
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from gymnasium.wrappers import RecordEpisodeStatistics
from residual_mppi_gym import MPPIConfig, ResidualMPPIPolicy, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.tuning import TuningProblem, compare_configs
from residual_mppi_gym.tuning import parse_config_line
from idp_rewards import cart_target, env_reward

STEPS = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
def make_env():
    return gym.make("InvertedDoublePendulum-v5")
def make_short():
    return gym.make("InvertedDoublePendulum-v5", max_episode_steps=300)

prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=make_env())
tuned = parse_config_line(open("/work/scratch/newcomer/tuned_guess_config.txt").read().strip())
zero = parse_config_line(open("/work/scratch/newcomer/tuned_config.txt").read().strip())
print("tuned:", tuned)
problem = TuningProblem(make_env, prior, cart_target, model, basic_reward=env_reward)

# step 5: policy, evaluate_policy, save / load
policy = ResidualMPPIPolicy(prior, cart_target, model, config=tuned)
t0 = time.time()
m, s = evaluate_policy(policy, make_vec_env(make_short, n_envs=2, seed=100), n_eval_episodes=2)
print(f"evaluate_policy(policy, vec 2 envs, 300 steps, 2 eps): {m:.1f} +- {s:.1f}  [{time.time()-t0:.0f}s]")
m0, s0 = evaluate_policy(prior, make_vec_env(make_short, n_envs=2, seed=100), n_eval_episodes=2)
print(f"evaluate_policy(prior, same): {m0:.1f} +- {s0:.1f}")
path = policy.save("/work/scratch/newcomer/idp_cart_policy")
print("saved", path, os.path.getsize(path), "bytes")
policy = ResidualMPPIPolicy.load(path, cart_target, env=make_env())
print("loaded; config equal:", policy.planner.config == tuned)

# RecordEpisodeStatistics loop on the wrapper
env = RecordEpisodeStatistics(ResidualMPPIWrapper(make_short(), prior, cart_target, model, config=tuned))
t0 = time.time()
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    obs, info = env.reset(seed=105)
    xs = []
    while True:
        obs, r, term, trunc, info = env.step(None)
        xs.append(obs[0])
        if term or trunc:
            break
print(f"RecordEpisodeStatistics: episode={info.get('episode')}, terminated={term}, truncated={trunc}, mean x={np.mean(xs):.3f} [{time.time()-t0:.0f}s]")
print("info keys:", sorted(info.keys()))
for w in {str(w.message)[:300] for w in caught}:
    print("  warning:", w)

# held-out comparison, the package's own tool
t0 = time.time()
check = compare_configs(problem, {"tuned": tuned, "zero-config": zero}, seeds=[100, 101, 102, 103, 104], episode_steps=STEPS)
print(f"compare_configs wall s {time.time()-t0:.0f}")
print(check.table())
for f in ("addon", "basic", "total", "score", "steps"):
    print(f, "tuned-prior", check.paired("tuned", "prior", f), "zero-prior", check.paired("zero-config", "prior", f))
for name, eps in check.episodes.items():
    print(name, [(e.seed, e.steps, e.terminated, round(e.total, 1), round(e.addon, 1)) for e in eps])
