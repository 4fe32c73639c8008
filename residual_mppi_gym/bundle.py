"""``CustomizationBundle``: one folder that reproduces a customization — prior, model, config, add-on, env.

A colleague gets the folder and runs ``residual-mppi run FOLDER --episodes 5``, or in Python::

    bundle = CustomizationBundle.load("cheetah_bundle")
    env = bundle.make_customized_env()          # the env wrapped by ResidualMPPIWrapper
    policy = bundle.policy                      # or the SB3-style ResidualMPPIPolicy

The folder holds:

* ``policy.zip``: the :class:`~residual_mppi_gym.ResidualMPPIPolicy` file (the
  :class:`~residual_mppi_gym.MPPIConfig`, the SB3 prior pickle-free, the model, the spaces;
  :mod:`residual_mppi_gym.policy_files`);
* ``bundle.json``: the env id and its ``gym.make`` keywords, and the rewards *by import path*
  (:class:`CodeRef`: ``module:qualname`` and, for a reward object, its constructor keywords) —
  code is named, never pickled;
* ``manifest.json``: the format, the package versions and the SHA-256 of both files.

**Trust.** Loading checks both files against the manifest, and the policy file member by member;
the checksums catch damage, not a deliberate edit (whoever edits ``bundle.json`` can rewrite
``manifest.json`` too). So nothing a bundle names runs code without ``trusted=True``: a reward
loads only if it is registered in ``residual_mppi_gym`` for the purpose
(:mod:`residual_mppi_gym.trust`; nothing else is imported, no name is walked), the env id
must be in gymnasium's registry (a ``module:`` part only for the package's env modules), and a
prior or model that needs SB3's unpickling loader or an import of its own needs trust as well
(README, *Security*).

**Atomic.** :meth:`CustomizationBundle.save` writes into a temporary folder next to the target
and renames it into place: a crash leaves the old bundle or the new one, never a mix.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym

from residual_mppi_gym.errors import CorruptFileError
from residual_mppi_gym.policy import ResidualMPPIPolicy
from residual_mppi_gym.trust import REWARD, check_env_id, import_object
from residual_mppi_gym.utils.integrity import verify_file
from residual_mppi_gym.utils.pipeline import read_manifest, write_manifest
from residual_mppi_gym.wrappers.residual_mppi import ResidualMPPIWrapper

#: The ``format`` of a bundle's ``manifest.json`` and ``bundle.json``.
BUNDLE_FORMAT = "residual_mppi_gym.bundle/1"
POLICY_FILE, BUNDLE_FILE, MANIFEST_FILE = "policy.zip", "bundle.json", "manifest.json"
_PLAIN = (str, int, float, bool, type(None))


def _plain(value: Any) -> bool:
    if isinstance(value, _PLAIN):
        return True
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    if isinstance(value, Mapping):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    return False


@dataclass(frozen=True)
class CodeRef:
    """A reward named by import path: ``target`` itself, or ``target(**kwargs)`` when ``kwargs`` is a dict.

    Example:
        >>> from residual_mppi_gym.rewards.pendulum import torque_penalty
        >>> ref = CodeRef.of(torque_penalty(2.0))
        >>> ref
        CodeRef(target='residual_mppi_gym.rewards.pendulum:TorquePenalty', kwargs={'weight': 2.0})
        >>> ref.resolve()
        TorquePenalty(weight=2.0)

    Attributes:
        target: ``"module:qualname"`` of a function, a class or a factory.
        kwargs: ``None``: ``target`` is the reward; a dict of plain data: ``target(**kwargs)`` is.
    """

    target: str
    kwargs: dict[str, Any] | None = field(default=None, hash=False)

    def __post_init__(self) -> None:
        module, sep, qualname = self.target.partition(":")
        if not sep or not module or not qualname or "<" in qualname:
            raise ValueError(f"target must be 'module:qualname' of an importable object, got {self.target!r}")
        if self.kwargs is not None and not (isinstance(self.kwargs, Mapping) and _plain(self.kwargs)):
            raise ValueError(f"kwargs must be None or a dict of plain data (JSON), got {self.kwargs!r}")

    @classmethod
    def of(cls, reward: Any) -> CodeRef:
        """The reference that rebuilds ``reward``: a module-level function, or an object ``type(r)(**vars(r))`` rebuilds.

        Raises:
            TypeError: a lambda, a local or ``__main__`` function, or an object whose attributes
                are not plain data or do not rebuild it (write the :class:`CodeRef` by hand).
        """
        hint = "give the reward as CodeRef('module:qualname', kwargs) by hand"
        if isinstance(reward, CodeRef):
            return reward
        if callable(reward) and hasattr(reward, "__qualname__") and not isinstance(reward, type):
            module, qualname = getattr(reward, "__module__", None), reward.__qualname__
            if not module or module == "__main__" or "<" in qualname:
                raise TypeError(f"{qualname} cannot be imported by name from another process ({module}); {hint}")
            return cls(f"{module}:{qualname}")
        kind = type(reward)
        state = getattr(reward, "__dict__", None)
        if kind.__module__ == "__main__" or "<" in kind.__qualname__ or state is None or not _plain(state):
            raise TypeError(f"{reward!r} is not an importable class with plain-data attributes; {hint}")
        try:
            rebuilt = kind(**state)
        except TypeError as exc:
            raise TypeError(f"{kind.__qualname__}(**{state}) does not rebuild {reward!r} ({exc}); {hint}") from exc
        if vars(rebuilt) != state:
            raise TypeError(f"{kind.__qualname__}(**{state}) differs from {reward!r}; {hint}")
        return cls(f"{kind.__module__}:{kind.__qualname__}", dict(state))

    def resolve(self, trusted: bool = False, source: str = "the bundle") -> Any:
        """Import ``target`` (and call it with ``kwargs``).

        Raises:
            UntrustedFileError: ``target`` is not a reward registered in ``residual_mppi_gym`` and
                not ``trusted`` (:func:`~residual_mppi_gym.trust.import_object`): nothing
                else is imported.
            CorruptFileError: it cannot be imported or built, or is not a reward.
        """
        obj = import_object(self.target, trusted=trusted, purpose=REWARD, source=source)
        if self.kwargs is not None:
            if not callable(obj):
                raise CorruptFileError(f"{source}: {self.target!r} is a {type(obj).__name__}, not a reward class or factory")
            try:
                obj = obj(**self.kwargs)
            except Exception as exc:  # a reward's constructor raises what it likes
                raise CorruptFileError(f"{source}: {self.target!r}(**{self.kwargs}) cannot be built ({exc})") from exc
        if not callable(obj) or isinstance(obj, type):
            raise CorruptFileError(
                f"{source}: {self.target!r} gives a {type(obj).__name__}, not a reward r(obs, action, next_obs); a reward "
                "class is named with its constructor's kwargs (a dict, {} for none)"
            )
        return obj

    def to_json(self) -> dict[str, Any]:
        """``{"target": ..., "kwargs": ...}``."""
        return {"target": self.target, "kwargs": None if self.kwargs is None else dict(self.kwargs)}

    @classmethod
    def from_json(cls, stored: Any, source: str) -> CodeRef:
        """The reference :meth:`to_json` wrote; ``CorruptFileError`` for anything else."""
        if not isinstance(stored, Mapping) or set(stored) != {"target", "kwargs"}:
            raise CorruptFileError(f"{source}: expected a reward reference {{'target', 'kwargs'}}, got {stored!r}")
        try:
            return cls(str(stored["target"]), stored["kwargs"])
        except ValueError as exc:
            raise CorruptFileError(f"{source}: {exc}") from exc


class CustomizationBundle:
    """A customization as one shareable folder.

    Args:
        policy: The :class:`~residual_mppi_gym.ResidualMPPIPolicy` (its prior, model and config).
        env_id: The Gymnasium id of the env it customizes.
        addon_reward: The add-on: a :class:`CodeRef`, or a reward :meth:`CodeRef.of` can name.
        env_kwargs: ``gym.make`` keywords (plain data).
        basic_reward: The basic reward for guided/full/valued objectives, named the same way.

    Raises:
        TypeError: a reward that cannot be named by import path, or ``env_kwargs`` that are not plain data.
    """

    def __init__(
        self,
        policy: ResidualMPPIPolicy,
        env_id: str,
        addon_reward: Any,
        *,
        env_kwargs: Mapping[str, Any] | None = None,
        basic_reward: Any | None = None,
    ) -> None:
        if not isinstance(policy, ResidualMPPIPolicy):
            raise TypeError(f"policy must be a ResidualMPPIPolicy, got {type(policy).__name__}")
        kwargs = dict(env_kwargs or {})
        if not _plain(kwargs):
            raise TypeError(f"env_kwargs must be plain data (JSON) to be saved, got {kwargs!r}")
        self.policy, self.env_id, self.env_kwargs = policy, str(env_id), kwargs
        self.addon = CodeRef.of(addon_reward)
        self.basic = None if basic_reward is None else CodeRef.of(basic_reward)

    def make_env(self, **overrides: Any) -> gym.Env[Any, Any]:
        """``gym.make(env_id, **env_kwargs, **overrides)`` (e.g. ``render_mode="rgb_array"``)."""
        return gym.make(self.env_id, **{**self.env_kwargs, **overrides})

    def make_customized_env(self, **overrides: Any) -> ResidualMPPIWrapper:
        """The env wrapped by a :class:`~residual_mppi_gym.ResidualMPPIWrapper` with the bundle's prior, model and config."""
        planner = self.policy.planner
        return ResidualMPPIWrapper(
            self.make_env(**overrides),
            planner.prior,
            self.policy.addon_reward,
            self.policy.dynamics,
            config=planner.config,
            basic_reward=self.policy.basic_reward,
        )

    def save(self, folder: str | os.PathLike[str]) -> Path:
        """Write the bundle to ``folder`` atomically (it is replaced whole if it exists).

        Returns:
            The folder.
        """
        target = Path(folder)
        target.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
        try:
            self.policy.save(stage / POLICY_FILE)
            description = {
                "format": BUNDLE_FORMAT,
                "env_id": self.env_id,
                "env_kwargs": self.env_kwargs,
                "addon_reward": self.addon.to_json(),
                "basic_reward": None if self.basic is None else self.basic.to_json(),
            }
            (stage / BUNDLE_FILE).write_text(json.dumps(description, indent=2) + "\n")
            write_manifest(stage, {"format": BUNDLE_FORMAT}, files=[POLICY_FILE, BUNDLE_FILE])
            old = target.with_name(f".{target.name}.old")
            if target.exists():
                shutil.rmtree(old, ignore_errors=True)
                os.replace(target, old)
            os.replace(stage, target)
            shutil.rmtree(old, ignore_errors=True)
        except BaseException:
            shutil.rmtree(stage, ignore_errors=True)
            raise
        return target

    @classmethod
    def load(cls, folder: str | os.PathLike[str], *, trusted: bool = False, device: str | None = None) -> CustomizationBundle:
        """Read a bundle :meth:`save` wrote.

        Args:
            folder: The bundle's folder.
            trusted: Allow what runs code: rewards and model classes that are not registered in
                ``residual_mppi_gym`` (:mod:`residual_mppi_gym.trust`), an env id whose
                ``module:`` part ``gym.make`` would import, a prior that needs SB3's unpickling loader.
            device: Torch device of the planner (default: the saved config's).

        Raises:
            FileNotFoundError: no such folder or a missing file.
            CorruptFileError: a file differs from the SHA-256 its manifest records, or is not a bundle's.
            UntrustedFileError: it names code that is not registered in the package (or an env
                module) and ``trusted`` is not set; nothing of it was imported.
            SpaceMismatchError: the env it names no longer has the saved spaces.
        """
        root = Path(folder)
        source = f"bundle {root}"
        manifest_path = root / MANIFEST_FILE
        if not manifest_path.is_file():
            raise FileNotFoundError(f"{root} is not a bundle: it has no {MANIFEST_FILE}")
        manifest = read_manifest(manifest_path, f"{source}'s {MANIFEST_FILE}")
        try:
            files = manifest["files"]
            if manifest.get("format") != BUNDLE_FORMAT or set(files) != {POLICY_FILE, BUNDLE_FILE}:
                raise ValueError(f"format {manifest.get('format')!r}, files {sorted(files)}")
        except (ValueError, KeyError, TypeError) as exc:
            raise CorruptFileError(f"{source}: {MANIFEST_FILE} is not a bundle manifest of {BUNDLE_FORMAT!r} ({exc})") from exc
        for name in (POLICY_FILE, BUNDLE_FILE):
            entry = files[name]
            expected = entry.get("sha256") if isinstance(entry, Mapping) else None
            if not isinstance(expected, str):
                raise CorruptFileError(f"{source}: {MANIFEST_FILE} records no SHA-256 for {name} (got {entry!r})")
            verify_file(root / name, expected, f"bundle's {name}")
        try:
            description = json.loads((root / BUNDLE_FILE).read_text())
        except (ValueError, UnicodeDecodeError) as exc:
            raise CorruptFileError(f"{source}: {BUNDLE_FILE} is not JSON ({exc})") from exc
        if not isinstance(description, dict) or description.get("format") != BUNDLE_FORMAT:
            raise CorruptFileError(f"{source}: {BUNDLE_FILE} is not of format {BUNDLE_FORMAT!r}")
        addon = CodeRef.from_json(description.get("addon_reward"), f"{source} ({BUNDLE_FILE})")
        basic_json = description.get("basic_reward")
        basic = None if basic_json is None else CodeRef.from_json(basic_json, f"{source} ({BUNDLE_FILE})")
        env_id, env_kwargs = description.get("env_id"), description.get("env_kwargs")
        if not isinstance(env_id, str) or not isinstance(env_kwargs, dict) or not _plain(env_kwargs):
            raise CorruptFileError(f"{source}: {BUNDLE_FILE} lacks a string env_id and a dict env_kwargs of plain data")
        env_id = check_env_id(env_id, trusted=trusted, source=f"{source} ({BUNDLE_FILE})")
        addon_fn = addon.resolve(trusted, source)
        basic_fn = None if basic is None else basic.resolve(trusted, source)
        try:
            env = gym.make(env_id, **env_kwargs)
        except (TypeError, gym.error.Error) as exc:
            raise CorruptFileError(f"{source}: gym.make({env_id!r}, **{env_kwargs}) fails ({type(exc).__name__}: {exc})") from exc
        try:
            policy = ResidualMPPIPolicy.load(
                root / POLICY_FILE, addon_fn, basic_reward=basic_fn, env=env, trusted=trusted, device=device
            )
        finally:
            env.close()
        bundle = cls(policy, env_id, addon, env_kwargs=env_kwargs, basic_reward=basic)
        return bundle
