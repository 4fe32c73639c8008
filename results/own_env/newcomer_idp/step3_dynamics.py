import time, os, json, warnings
import torch, gymnasium as gym
torch.set_num_threads(1)
from stable_baselines3 import SAC
from residual_mppi_gym.dynamics import DynamicsTrainingConfig, MLPDynamics
from residual_mppi_gym.pipelines.learn_dynamics import LearnConfig, learn_dynamics
from idp_rewards import full_task

def make_env():
    return gym.make("InvertedDoublePendulum-v5", max_episode_steps=250)

prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
t0 = time.time()
learn = LearnConfig(DynamicsTrainingConfig(max_steps=3000, eval_every=250), progress=False)  # default 4x256 Mish
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    model, report = learn_dynamics(make_env(), prior, steps=10000, held_out=0.25, config=learn, addon=full_task)
print("learn_dynamics wall s", round(time.time() - t0, 1))
for w in caught:
    print("WARNING:", w.category.__name__, str(w.message)[:300])
print(report.summary())
beats = all(m < z for m, z in zip(report.open_loop_error, report.zero_model_error))
print("beats zero-change at every step:", beats)
print("change_spearman", report.ranking.change_spearman, "> 0.9:", report.ranking.change_spearman > 0.9)
print("simulator ranking:", report.simulator)
model.save("/work/scratch/newcomer/idp_mlp.pt")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=make_env())
json.dump(report.to_dict(), open("/work/scratch/newcomer/dyn_report.json", "w"), indent=1, default=str)
print("saved + reloaded ok")
