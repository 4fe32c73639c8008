import warnings, dataclasses, time, torch, gymnasium as gym
torch.set_num_threads(1)
from stable_baselines3 import SAC
from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import MLPDynamics
from idp_rewards import cart_target, tip_down
prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=gym.make("InvertedDoublePendulum-v5"))
for label, kw in [("do_no_harm=True", dict(do_no_harm=True)), ("termination='mask'", dict(termination="mask"))]:
    cfg = MPPIConfig(horizon=10, samples=256, noise_std=0.2, temperature=0.1, prior_weight=0.01, **kw)
    env = ResidualMPPIWrapper(gym.make("InvertedDoublePendulum-v5", max_episode_steps=300), prior, cart_target, model, config=cfg, terminated=tip_down)
    t0 = time.time()
    for s in (200, 201, 202):
        env.reset(seed=s); n = 0; add = 0
        while True:
            o, r, term, trunc, info = env.step(None); n += 1; add += info["addon_reward"]
            if term or trunc: break
        print(label, "seed", s, "steps", n, "terminated", term, "addon", round(float(add), 1), "x", round(float(o[0]), 3),
              "terminated_fraction", getattr(info["plan"], "terminated_fraction", None))
    print(label, f"{(time.time()-t0):.0f}s")
