"""What ``tune`` searches (:class:`SearchSpace`) and how a configuration is written out (:func:`config_line`).

Example:
    >>> from residual_mppi_gym import MPPIConfig
    >>> config = MPPIConfig(horizon=4, samples=128, noise_std=0.3, temperature=0.05, prior_weight=0.2, control_cost="abs")
    >>> line = config_line(config)
    >>> line
    "MPPIConfig(horizon=4, samples=128, noise_std=0.3, temperature=0.05, prior_weight=0.2, control_cost='abs')"
    >>> parse_config_line(line) == config
    True
    >>> SearchSpace(temperature=(1.0, 0.1))
    Traceback (most recent call last):
    ...
    ValueError: SearchSpace.temperature must be (low, high) with 0 < low <= high, both finite, got (1.0, 0.1)
"""

from __future__ import annotations

import ast
import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from residual_mppi_gym.planner.config import MPPIConfig

#: The fields every printed line names, even at their defaults: what ``tune`` chooses, and the control cost
#: (its default changed once, so a line states it).
_ALWAYS = ("horizon", "samples", "noise_std", "temperature", "prior_weight", "control_cost")


def _range(name: str, value: Any) -> tuple[float, float]:
    ok = isinstance(value, (tuple, list)) and len(value) == 2
    ok = ok and all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in value)
    if not ok or not (0 < value[0] <= value[1]):
        raise ValueError(f"SearchSpace.{name} must be (low, high) with 0 < low <= high, both finite, got {value!r}")
    return float(value[0]), float(value[1])


def _choices(name: str, value: Any) -> tuple[int, ...]:
    ok = isinstance(value, (tuple, list)) and len(value) > 0
    ok = ok and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) and int(v) >= 1 for v in value)
    if not ok:
        raise ValueError(f"SearchSpace.{name} must be a non-empty sequence of integers >= 1, got {value!r}")
    return tuple(sorted({int(v) for v in value}))


@dataclass(frozen=True)
class SearchSpace:
    """The ranges ``tune`` draws from.

    ``σ``, ``λ`` and ``ω′`` are drawn log-uniformly (each spans decades across the presets: ``ω′``
    from 1e-7 to 1, ``λ`` from 1e-5 to 1); ``K`` and ``T`` from their choices, and only under a
    per-step time budget (without one, more samples are never worse, so they stay the base
    configuration's).

    Attributes:
        noise_std: ``(low, high)`` of ``σ`` (one for all action dimensions), in the env's action
            units; ``None``: ``(0.01, 1) ×`` the action box's mean half-width.
        temperature: ``(low, high)`` of ``λ``.
        prior_weight: ``(low, high)`` of ``ω′`` (searched for the residual objective only).
        samples: The choices of ``K``.
        horizons: The choices of ``T``.
    """

    noise_std: tuple[float, float] | None = None
    temperature: tuple[float, float] = (1e-6, 10.0)
    prior_weight: tuple[float, float] = (1e-8, 10.0)
    samples: tuple[int, ...] = (64, 128, 256, 512, 1024, 2048, 4096)
    horizons: tuple[int, ...] = (1, 2, 3, 5, 8, 10, 15)

    def __post_init__(self) -> None:
        if self.noise_std is not None:
            object.__setattr__(self, "noise_std", _range("noise_std", self.noise_std))
        object.__setattr__(self, "temperature", _range("temperature", self.temperature))
        object.__setattr__(self, "prior_weight", _range("prior_weight", self.prior_weight))
        object.__setattr__(self, "samples", _choices("samples", self.samples))
        object.__setattr__(self, "horizons", _choices("horizons", self.horizons))

    def resolve(self, action_space: gym.spaces.Box) -> SearchSpace:
        """This space with ``noise_std`` made concrete for ``action_space``.

        Raises:
            ValueError: ``noise_std`` is ``None`` and the action box is unbounded.
        """
        if self.noise_std is not None:
            return self
        width = np.asarray(action_space.high, dtype=np.float64) - np.asarray(action_space.low, dtype=np.float64)
        if not np.all(np.isfinite(width)):
            raise ValueError(
                "the action space is unbounded, so the σ range cannot be read from it; give SearchSpace(noise_std=(low, high))"
            )
        half = float(np.mean(width)) / 2.0
        return dataclasses.replace(self, noise_std=(0.01 * half, half))

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready fields (lists for tuples)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def _literal(name: str, value: Any) -> Any:
    if name == "noise_std" and len(value) == 1:
        return value[0]
    if name == "dtype":
        return str(value).removeprefix("torch.")
    return value


def config_line(config: MPPIConfig) -> str:
    """``config`` as a ready ``MPPIConfig(...)`` line: K, T, σ, λ, ω′, the control cost, every field off its default.

    Floats are written with ``repr`` (shortest round-trip), so the line evaluates to an equal config.
    """
    default = MPPIConfig()
    parts = []
    for f in dataclasses.fields(MPPIConfig):
        value = getattr(config, f.name)
        if f.name in _ALWAYS or value != getattr(default, f.name):
            parts.append(f"{f.name}={_literal(f.name, value)!r}")
    return f"MPPIConfig({', '.join(parts)})"


def parse_config_line(text: str) -> MPPIConfig:
    """The :class:`MPPIConfig` of a line ``MPPIConfig(name=literal, ...)`` (as :func:`config_line` writes), read safely.

    Only keyword arguments with literal values are accepted; nothing is evaluated.

    Raises:
        ValueError: the text is not such a line, or names a field ``MPPIConfig`` refuses.
    """
    try:
        node = ast.parse(text.strip(), mode="eval").body
    except SyntaxError as exc:
        raise ValueError(f"expected a line MPPIConfig(horizon=..., samples=..., ...), got {text!r} ({exc.msg})") from None
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "MPPIConfig" and not node.args):
        raise ValueError(f"expected a line MPPIConfig(name=value, ...) with keyword arguments only, got {text!r}")
    fields = {f.name for f in dataclasses.fields(MPPIConfig)}
    kwargs = {}
    for keyword in node.keywords:
        if keyword.arg is None or keyword.arg not in fields:
            raise ValueError(f"MPPIConfig has no field {keyword.arg!r}; its fields: {', '.join(sorted(fields))}")
        try:
            kwargs[keyword.arg] = ast.literal_eval(keyword.value)
        except ValueError:
            raise ValueError(f"MPPIConfig({keyword.arg}=...) must be a literal (a number, string, tuple), in {text!r}") from None
    return MPPIConfig(**kwargs)
