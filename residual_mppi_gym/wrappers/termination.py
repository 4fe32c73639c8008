"""End an episode when a MuJoCo body's root turns over (for training priors that must not flip).

Gymnasium's Ant ends an episode only when its torso's height leaves ``healthy_z_range``; an Ant
on its back stays "healthy" for the rest of the episode (its torso is still above 0.2 m), so
the return punishes a flip only through the progress it loses. A prior trained with
:class:`FlipTermination` loses every later reward by flipping instead, which is the incentive
``healthy_reward`` gives against falling (``--terminate-on-flip`` of
:mod:`residual_mppi_gym.pipelines.train_prior`). Evaluation runs on the env as it is.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from residual_mppi_gym.utils.finite import require_finite_action


def quaternion_up_z(x: float, y: float) -> float:
    """The world z component of a body's up axis from its unit quaternion's ``x`` and ``y``: ``1 − 2(x² + y²)``."""
    return 1.0 - 2.0 * (x * x + y * y)


def root_up_z(env: gym.Env) -> float | None:
    """The world z component of the root body's up axis (1 upright, −1 on its back).

    Args:
        env: A MuJoCo env (any wrappers around it); its first joint must be a free joint.

    Returns:
        ``1 − 2(x² + y²)`` of the root quaternion ``(w, x, y, z) = qpos[3:7]``, the third
        component of the body's z axis in world coordinates; ``None`` if the env has no MuJoCo
        model or its first joint is not free (a planar Hopper, a Swimmer).
    """
    base: Any = env.unwrapped
    model, data = getattr(base, "model", None), getattr(base, "data", None)
    if model is None or data is None or model.njnt == 0 or int(model.jnt_type[0]) != 0:  # 0: mjJNT_FREE
        return None
    return quaternion_up_z(float(data.qpos[4]), float(data.qpos[5]))


def require_free_root(env: gym.Env, wrapper: str) -> None:
    """Refuse an env :func:`root_up_z` cannot read, naming the ``wrapper`` that needs it.

    Raises:
        ValueError: ``env`` has no MuJoCo model or its first joint is not a free joint.
    """
    if root_up_z(env) is None:
        spec = getattr(env, "spec", None)
        raise ValueError(
            f"{wrapper} needs a MuJoCo env whose first joint is a free joint (Ant, Humanoid), got "
            f"{spec.id if spec is not None else type(env.unwrapped).__name__}: it has no free root to turn over"
        )


class FlipTermination(gym.Wrapper):
    """Terminates the episode when the root body's up axis falls below ``min_up_z``.

    The step that turns the body over is returned with ``terminated=True`` and
    ``info["flipped"] = True`` (every other step has ``info["flipped"] = False``); its reward is
    the env's.

    Args:
        env: A MuJoCo env whose first joint is free (Ant, Humanoid).
        min_up_z: The threshold on :func:`root_up_z`, in (−1, 1): 0 ends the episode once the
            body is tilted past 90°.

    Raises:
        ValueError: ``env``'s first joint is not a free joint, or ``min_up_z`` outside (−1, 1).
    """

    def __init__(self, env: gym.Env, min_up_z: float = 0.0) -> None:
        super().__init__(env)
        if not -1.0 < min_up_z < 1.0:
            raise ValueError(f"min_up_z must lie in (-1, 1) (the z of a unit axis), got {min_up_z}")
        require_free_root(env, "FlipTermination")
        self.min_up_z = float(min_up_z)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        """Step the env; terminate if the root is now turned over (a non-finite action raises ``NonFiniteActionError``)."""
        if action is not None:  # None: the env below acts on its own
            require_finite_action(action, "the action given to FlipTermination.step")
        obs, reward, terminated, truncated, info = self.env.step(action)
        up = root_up_z(self.env)
        flipped = up is not None and up < self.min_up_z
        info = {**info, "flipped": flipped}
        return obs, reward, bool(terminated or flipped), truncated, info
