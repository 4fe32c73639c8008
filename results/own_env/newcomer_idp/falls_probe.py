import warnings, numpy as np, torch, gymnasium as gym
torch.set_num_threads(1)
from stable_baselines3 import SAC
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper, ResidualMPPIPolicy, AddonRewardWrapper
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.errors import ResidualMPPIWarning
from idp_rewards import cart_target
prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=gym.make("InvertedDoublePendulum-v5"))
bad = MPPIConfig(horizon=10, samples=256, noise_std=0.2, temperature=0.1, prior_weight=0.01)
env = ResidualMPPIWrapper(gym.make("InvertedDoublePendulum-v5", max_episode_steps=300), prior, cart_target, model, config=bad)
for ep in range(3):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.reset(seed=200 + ep); n = 0
        while True:
            o, r, term, trunc, info = env.step(None); n += 1
            if term or trunc: break
    ws = [str(w.message)[:120] for w in caught if issubclass(w.category, ResidualMPPIWarning)]
    print(f"wrapper episode {ep}: steps={n} terminated={term} terminated_under_planning={info['terminated_under_planning']} ResidualMPPIWarnings={len(ws)} {ws}")
# the same wrapper with default warnings filter (what a user sees in a script)
print("--- default warnings filter, new wrapper, 2 episodes:")
env = ResidualMPPIWrapper(gym.make("InvertedDoublePendulum-v5", max_episode_steps=300), prior, cart_target, model, config=bad)
for ep in range(2):
    env.reset(seed=210 + ep)
    while True:
        o, r, term, trunc, info = env.step(None)
        if term or trunc: break
    print(f"  episode {ep} ended terminated={term}")
print("--- policy under evaluate_policy (plain env):")
policy = ResidualMPPIPolicy(prior, cart_target, model, config=bad)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    m, s = evaluate_policy(policy, Monitor(gym.make("InvertedDoublePendulum-v5", max_episode_steps=300)), n_eval_episodes=2)
print(f"  evaluate_policy mean {m:.1f} +- {s:.1f}; warnings: {[str(w.message)[:120] for w in caught]}")
rs, ls = evaluate_policy(policy, Monitor(gym.make("InvertedDoublePendulum-v5", max_episode_steps=300)), n_eval_episodes=2, return_episode_rewards=True)
print("  return_episode_rewards:", rs, ls)
print("--- AddonRewardWrapper under evaluate_policy:")
scored = Monitor(AddonRewardWrapper(gym.make("InvertedDoublePendulum-v5", max_episode_steps=300), cart_target))
m, s = evaluate_policy(policy, scored, n_eval_episodes=1)
print("  ", m, s)
