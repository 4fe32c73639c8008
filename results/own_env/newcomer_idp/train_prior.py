import time, torch, gymnasium as gym, numpy as np
torch.set_num_threads(1)
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import EvalCallback, StopTrainingOnRewardThreshold
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
t0 = time.time()
env = Monitor(gym.make("InvertedDoublePendulum-v5"))
eval_env = Monitor(gym.make("InvertedDoublePendulum-v5"))
stop = StopTrainingOnRewardThreshold(reward_threshold=9000, verbose=1)
cb = EvalCallback(eval_env, callback_on_new_best=stop, eval_freq=2500, n_eval_episodes=3, deterministic=True, verbose=1)
model = SAC("MlpPolicy", env, seed=0, verbose=0)
model.learn(total_timesteps=30_000, callback=cb)
print("trained steps", model.num_timesteps, "time", time.time() - t0, flush=True)
model.save("/work/scratch/newcomer/idp_sac.zip")
eval_env.reset(seed=1000)
m, s = evaluate_policy(model, eval_env, n_eval_episodes=5, deterministic=True)
print(f"final eval return {m:.1f} +- {s:.1f} over 5 episodes; total time {time.time()-t0:.0f}s", flush=True)
