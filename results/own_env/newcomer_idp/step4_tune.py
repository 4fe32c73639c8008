import time, sys, warnings, json
import torch, gymnasium as gym
torch.set_num_threads(1)
from stable_baselines3 import SAC
from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.tuning import TuningProblem, tune_config
from idp_rewards import cart_target, env_reward

TRIALS = int(sys.argv[1]) if len(sys.argv) > 1 else 8
def make_env():
    return gym.make("InvertedDoublePendulum-v5")

prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=make_env())
problem = TuningProblem(make_env, prior, cart_target, model, basic_reward=env_reward)  # the wrapper's order
t0 = time.time()
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    result = tune_config(problem, search_space="auto", trials=TRIALS, episode_steps=200, seeds=[0, 1, 2],
                         storage="sqlite:////work/scratch/newcomer/tune_zero.db")
print("zero-config tune wall s", round(time.time() - t0, 1))
seen = set()
for w in caught:
    k = (w.category.__name__, str(w.message)[:200])
    if k not in seen:
        seen.add(k); print("WARNING:", w.category.__name__, str(w.message)[:400])
print(result.table())
print(result.config_line())
open("/work/scratch/newcomer/tuned_config.txt", "w").write(result.config_line() + "\n")
