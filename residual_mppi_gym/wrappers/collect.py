"""``ExplorationNoiseCollector``: add exploration noise to actions and record every transition."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.priors.base import require_box
from residual_mppi_gym.utils.finite import require_finite_action
from residual_mppi_gym.wrappers.common import TransitionWrapper, finite_transition

DEFAULT_NOISE_STD = 0.1


class ExplorationNoiseCollector(TransitionWrapper, gym.utils.RecordConstructorArgs):
    """Record ``(obs, action, next_obs, reward, terminated, truncated)`` with exploration noise.

    Two kinds of noise (the paper's Sec. 3.2 "exploration noise"):

    * ``noise_std=σ``: the executed action is ``clip(a + N(0, σ²))`` around the action given;
    * ``prior=model``: the executed action is a *sample* of the prior's own distribution at
      the current observation (``model.predict(obs, deterministic=False)``), as the paper's
      MuJoCo pipeline does; the action given to ``step`` is then ignored.

    The executed action is reported in ``info["executed_action"]``; it is always finite (a
    non-finite one raises :class:`~residual_mppi_gym.errors.NonFiniteActionError` before
    anything is executed). Transitions whose observations or reward are not finite are not
    stored: they are counted in :attr:`skipped_nonfinite` and flagged in
    ``info["transition_skipped"]``. Episodes end in the dataset on termination, truncation
    and on ``reset``. With ``save_path`` the dataset is
    saved atomically every ``save_every`` steps and at ``close``, so a long collection run
    that is interrupted loses at most ``save_every`` steps.

    Args:
        env: The env (Box action space; Box or Dict-of-Box observations: dicts are stored
            flattened, with the dataset's :class:`~residual_mppi_gym.spaces.ObservationCodec`).
        dataset: Where transitions go (a new one if ``None``).
        noise_std: Std of the Gaussian noise, scalar or per action dimension, in action units
            (finite, ``>= 0``); default 0.1 when no ``prior`` is given.
        prior: An SB3 model sampled for the action instead (mutually exclusive with ``noise_std``).
        seed: Seed of the noise.
        save_path: Optional ``.npz`` file the dataset is saved to.
        save_every: Steps between saves when ``save_path`` is set.
    """

    def __init__(
        self,
        env: gym.Env,
        dataset: TransitionDataset | None = None,
        noise_std: float | np.ndarray | None = None,
        prior: Any | None = None,
        seed: int | None = None,
        save_path: str | os.PathLike[str] | None = None,
        save_every: int = 10_000,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, noise_std=noise_std, seed=seed, save_every=save_every)
        gym.Wrapper.__init__(self, env)
        self._box = require_box(env.action_space, "env action space")
        if prior is not None and noise_std not in (None, 0, 0.0):
            raise ValueError("give either noise_std (Gaussian around the given action) or prior (sample the prior), not both")
        if prior is None and noise_std is None:
            noise_std = DEFAULT_NOISE_STD
        if prior is not None and not callable(getattr(prior, "predict", None)):
            raise TypeError(f"prior must have SB3's predict(obs, deterministic=False), got {type(prior).__name__}")
        try:
            std = (
                np.zeros(self._box.shape) if noise_std is None else np.broadcast_to(np.asarray(noise_std, float), self._box.shape)
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"noise_std must be a float or one per action dimension (shape {self._box.shape}), got {noise_std!r}"
            ) from exc
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError(f"noise_std must be finite and >= 0, got {noise_std!r}")
        self.noise_std = std
        self.prior = prior
        if dataset is not None and (isinstance(env.observation_space, gym.spaces.Dict) or dataset.observation_codec):
            dataset.check_env_observations(env.observation_space, "the dataset given")
        self.dataset = dataset if dataset is not None else TransitionDataset(env.observation_space, env.action_space)
        self.rng = np.random.default_rng(seed)
        self._noise_seed = seed
        self.save_path, self.save_every = save_path, int(save_every)
        self._since_save = 0
        self.skipped_nonfinite = 0

    def on_reset(self, seed: int | None) -> None:  # noqa: D102
        self.dataset.end_episode()

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:  # noqa: D102
        obs = self.step_start()
        if self.prior is not None:
            executed, _ = self.prior.predict(obs, deterministic=False)
            require_finite_action(executed, "the prior's sampled action (ExplorationNoiseCollector)")
        else:
            base = require_finite_action(action, "the action given to ExplorationNoiseCollector.step")
            executed = np.asarray(base, dtype=np.float64) + self.rng.normal(0.0, 1.0, self._box.shape) * self.noise_std
        executed = np.clip(executed, self._box.low, self._box.high).astype(self._box.dtype)
        next_obs, reward, terminated, truncated, info = self.env.step(executed)
        stored = finite_transition(obs, next_obs, reward)
        if stored:  # skips a value beyond float32's range (stored as inf) too
            skipped = self.dataset.skipped_nonfinite
            self.dataset.add(obs, executed, next_obs, float(reward), bool(terminated), bool(truncated), nonfinite="skip")
            stored = self.dataset.skipped_nonfinite == skipped
        else:
            self.dataset.skip(bool(terminated), bool(truncated))  # the transitions around it do not chain
        if not stored:
            self.skipped_nonfinite += 1
        self.step_end(next_obs)
        self._since_save += 1
        if self.save_path is not None and self._since_save >= self.save_every:
            self.flush()
        info = dict(info)
        info["executed_action"] = executed
        info["transition_skipped"] = not stored
        return next_obs, reward, terminated, truncated, info

    def noise_metadata(self) -> dict[str, Any]:
        """What the noise was, JSON-able: for a dataset's metadata (``TransitionDataset.to_minari(metadata=...)``).

        ``{"collector": "ExplorationNoiseCollector", "noise": "prior_sample" | "gaussian",
        "noise_std": [σ per action dimension] (gaussian) | None, "prior": the prior's class (prior_sample) | None,
        "seed": the noise seed}``.
        """
        sampled = self.prior is not None
        return {
            "collector": type(self).__name__,
            "noise": "prior_sample" if sampled else "gaussian",
            "noise_std": None if sampled else [float(s) for s in self.noise_std],
            "prior": type(self.prior).__name__ if sampled else None,
            "seed": self._noise_seed,
        }

    def flush(self) -> None:
        """Save the dataset now (if ``save_path`` was given)."""
        if self.save_path is not None:
            self.dataset.save(self.save_path)
            self._since_save = 0

    def close(self) -> None:  # noqa: D102
        self.flush()
        super().close()


def collect(
    env: gym.Env,
    policy: Any | None = None,
    steps: int = 1000,
    *,
    seed: int = 0,
    progress: bool = True,
) -> TransitionDataset:
    """Drive ``policy`` through ``env`` for ``steps`` steps; return the dataset it filled.

    Args:
        env: An :class:`ExplorationNoiseCollector` (or an env wrapping one).
        policy: An SB3-style model (``predict``) or a callable ``obs -> action``; not needed
            (``None``) when the collector samples its own ``prior``, which then acts.
        steps: Environment steps to take.
        seed: Seed of the first reset (later resets continue the env's RNG).
        progress: Show a tqdm progress bar.
    """
    collector = env
    while not isinstance(collector, ExplorationNoiseCollector):
        if not isinstance(collector, gym.Wrapper):
            raise TypeError("collect() needs an env wrapped in ExplorationNoiseCollector")
        collector = collector.env
    if policy is None:
        if collector.prior is None:
            raise ValueError("collect() needs a policy: the collector has no prior of its own (it adds noise to given actions)")
        act: Callable[[Any], Any] = lambda o: np.zeros(collector._box.shape)  # noqa: E731 - ignored: the prior acts
    elif hasattr(policy, "predict"):
        act = lambda o: policy.predict(o, deterministic=True)[0]  # noqa: E731
    elif callable(policy):
        act = policy
    else:
        raise TypeError(f"policy must have predict(obs) or be a callable obs -> action, got {type(policy).__name__}")
    obs, _ = env.reset(seed=seed)
    for _ in tqdm(range(steps), desc="collect", disable=not progress, leave=False):
        obs, _, terminated, truncated, _ = env.step(require_finite_action(act(obs), "the collecting policy's action"))
        if terminated or truncated:
            obs, _ = env.reset()
    collector.flush()
    return collector.dataset
