"""Batched torch rewards for InvertedDoublePendulum-v5, (N, 9), (N, 1), (N, 9) -> (N,)."""
import torch

TARGET_X = -0.3
ADDON_WEIGHT = 5.0


def cart_target(obs, action, next_obs):
    """Add-on: keep the cart near x = -0.3 (obs index 0): -5 |x' + 0.3| per step."""
    return -ADDON_WEIGHT * (next_obs[:, 0] - TARGET_X).abs()


def _tip(o):
    x, s1, s2, c1, c2 = o[:, 0], o[:, 1], o[:, 2], o[:, 3], o[:, 4]
    s12 = s1 * c2 + c1 * s2
    c12 = c1 * c2 - s1 * s2
    return x + 0.6 * s1 + 0.6 * s12, 0.6 * c1 + 0.6 * c12


def tip_down(obs, action, next_obs):
    """The env's termination: the tip's height y <= 1."""
    return _tip(next_obs)[1] <= 1.0


def env_reward(obs, action, next_obs):
    """The env's own reward (gymnasium v5 _get_rew), computed from next_obs."""
    x, y = _tip(next_obs)
    v1, v2 = next_obs[:, 6], next_obs[:, 7]
    alive = 10.0 * (~(y <= 1.0)).to(next_obs.dtype)
    return alive - (0.01 * x**2 + (y - 2.0) ** 2) - (1e-3 * v1**2 + 5e-3 * v2**2)


def full_task(obs, action, next_obs):
    return env_reward(obs, action, next_obs) + cart_target(obs, action, next_obs)
