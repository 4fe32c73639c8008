import warnings, torch, gymnasium as gym
torch.set_num_threads(1)
from stable_baselines3 import SAC, PPO
from residual_mppi_gym import MPPIConfig
from residual_mppi_gym.dynamics import MLPDynamics
from residual_mppi_gym.tuning import TuningProblem, compare_configs, tune_config
from idp_rewards import cart_target, env_reward
def make_env():
    return gym.make("InvertedDoublePendulum-v5", max_episode_steps=20)
prior = SAC.load("/work/scratch/newcomer/idp_sac.zip")
model = MLPDynamics.load("/work/scratch/newcomer/idp_mlp.pt", env=make_env())
cfg = MPPIConfig(horizon=3, samples=32, noise_std=0.1, temperature=0.1, prior_weight=0.01)
ip = gym.make("InvertedPendulum-v5"); other = MLPDynamics(ip.observation_space, ip.action_space, hidden=(16,))
cp = gym.make("CartPole-v1"); ppo = PPO("MlpPolicy", cp, seed=0, device="cpu")
col = lambda o, a, n: -(n[:, :1] + 0.3).abs()
scalar = lambda o, a, n: torch.tensor(-1.0)
cases = {
 "swap addon<->dynamics": TuningProblem(make_env, prior, model, cart_target, basic_reward=env_reward),
 "add-on (N,1)": TuningProblem(make_env, prior, col, model, basic_reward=env_reward),
 "add-on 0-d": TuningProblem(make_env, prior, scalar, model, basic_reward=env_reward),
 "model of InvertedPendulum": TuningProblem(make_env, prior, cart_target, other, basic_reward=env_reward),
 "CartPole": TuningProblem(lambda: gym.make("CartPole-v1"), ppo, lambda o, a, n: -n[:, 0].abs(), model),
 "basic_reward (N,1)": TuningProblem(make_env, prior, cart_target, model, basic_reward=col),
}
for name, prob in cases.items():
    for fn_name, fn in [("compare_configs", lambda p: compare_configs(p, {"x": cfg}, seeds=[100], episode_steps=5, progress=False).table()[:150]),
                        ("tune_config", lambda p: tune_config(p, base_config=cfg, trials=1, episode_steps=5, seeds=[0], progress=False).config_line())]:
        print(f"\n=== {fn_name}: {name}")
        try:
            print("NO ERROR:", fn(prob))
        except Exception as e:
            print(f"{type(e).__module__}.{type(e).__name__}: {str(e)[:600]}")
