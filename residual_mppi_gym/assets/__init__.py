"""Shipped model files (priors, dynamics) with their manifests; loading needs no network."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

ASSETS = Path(__file__).resolve().parent


def available_priors() -> list[str]:
    """Names of the shipped priors."""
    return sorted(p.name for p in (ASSETS / "priors").iterdir() if (p / "model.zip").exists())


def prior_path(name: str) -> Path:
    """Path of a shipped prior's ``model.zip``.

    Raises:
        FileNotFoundError: with the list of shipped priors, if ``name`` is not one.
    """
    path = ASSETS / "priors" / name / "model.zip"
    if not path.exists():
        raise FileNotFoundError(f"no shipped prior called {name!r}; shipped: {available_priors()}")
    return path


def prior_manifest(name: str) -> dict[str, Any]:
    """The manifest (how it was trained, its evaluation return) of a shipped prior."""
    return json.loads((prior_path(name).parent / "manifest.json").read_text())


def load_prior(name: str, device: str = "cpu") -> Any:
    """Load a shipped prior as its SB3 model (the algorithm is read from its manifest)."""
    from residual_mppi_gym.priors.training import algo_class

    cls = algo_class(prior_manifest(name)["algo"])
    return cls.load(prior_path(name), device=device)


def dynamics_path(name: str) -> Path:
    """Path of a shipped dynamics model's ``model.pt`` (load it with ``MLPDynamics.load``)."""
    path = ASSETS / "dynamics" / name / "model.pt"
    if not path.exists():
        shipped = sorted(p.name for p in (ASSETS / "dynamics").iterdir() if (p / "model.pt").exists())
        raise FileNotFoundError(f"no shipped dynamics model called {name!r}; shipped: {shipped}")
    return path


def load_dynamics(name: str, env: Any | None = None, device: str = "cpu") -> Any:
    """Load a shipped dynamics model; with ``env``, check it was made for the env's spaces."""
    from residual_mppi_gym.dynamics.mlp import MLPDynamics

    return MLPDynamics.load(dynamics_path(name), env=env, map_location=device)
