import warnings, numpy as np, torch, gymnasium as gym, time
torch.set_num_threads(1)
from stable_baselines3 import SAC
from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
from residual_mppi_gym.dynamics import MLPDynamics
from idp_rewards import cart_target
prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=gym.make("InvertedDoublePendulum-v5"))
for cfg in [MPPIConfig(horizon=10, samples=256, noise_std=0.1, temperature=1.0, prior_weight=0.01),
            MPPIConfig(horizon=10, samples=256, noise_std=0.2, temperature=0.1, prior_weight=0.01)]:
    pilot = ResidualMPPIWrapper(gym.make("InvertedDoublePendulum-v5"), prior, cart_target, model, config=cfg)
    pilot.reset(seed=7)
    t0=time.time()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        infos = []
        for _ in range(40):
            o, r, term, trunc, info = pilot.step(None); infos.append(info)
            if term or trunc: print("ended", term, trunc); break
    sp = [i["plan"].score_spread for i in infos]
    s_R = float(np.median([s["addon"] for s in sp])); s_pi = float(np.median([s["log_prob"] for s in sp])) / cfg.prior_weight
    print(cfg.noise_std, cfg.temperature, f"s_R={s_R:.3g} s_pi={s_pi:.3g} rho={cfg.prior_weight*s_pi/s_R:.2g} lam/s_R={cfg.temperature/s_R:.2g}",
          "ESS med", np.median([i["plan"].effective_sample_size for i in infos]),
          "mean|du|", np.mean([abs(i["executed_action"]-i["prior_action"]).max() for i in infos]), "x", o[0], f"{(time.time()-t0)/len(infos)*1000:.0f} ms/step",
          "inert", sum(i["inert"] for i in infos))
    for w in {str(w.message)[:200] for w in caught}: print("  warning:", w)
