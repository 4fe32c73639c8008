"""``EnsembleDynamics``: ``E`` :class:`~residual_mppi_gym.dynamics.MLPDynamics` members, one batched forward.

An ensemble knows where it is uncertain: its members were trained on different bootstrap
resamples of the data (:func:`train_ensemble`, each with the same multi-step loss as a single
model), so they agree where the data was and drift apart away from it (PETS, MBPO). The
planner reads that disagreement per sample and step (:meth:`EnsembleDynamics.step_with_disagreement`)
and can penalise or mask samples by it (``MPPIConfig.uncertainty_penalty`` /
``uncertainty_threshold``; docs/do_no_harm.md).

Prediction, for ``N`` rows: every member predicts ``x̂_e = F_e(x, u)`` in one ``bmm`` per layer
(weights stacked ``(E, in, out)``), then

* ``propagation="mean"`` (default): the next observation is ``mean_e x̂_e``;
* ``propagation="fixed"``: row ``i`` follows member ``i mod E`` (PETS' TS∞: each sample keeps
  one member for the whole horizon, so the spread of the samples carries the model's);

and the disagreement of row ``i`` is ``d_i = sqrt(mean_j var_e(x̂_{e,ij}) / σ_j²)``, the members'
standard deviation in units of the observation's spread in the training data (``σ_j`` the
members' mean ``obs_std``), root-mean-squared over the ``n`` observation dimensions: the same
units as the models' scaled error (:meth:`MLPDynamics.scaled_error`).

The cost of a step is ``E`` times a single member's (all members run on all rows, which is
what measuring disagreement needs). The forward runs in float32 whatever the planner's
``precision`` is.

File format ``residual_mppi_gym.EnsembleDynamics/1``: the members' state dicts and constructor
parameters, the propagation and how it was trained, sealed like every model file.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from typing import Any, Literal, cast

import numpy as np
import torch
from torch import nn

from residual_mppi_gym.dynamics.dataset import TransitionDataset
from residual_mppi_gym.dynamics.mlp import MLPDynamics
from residual_mppi_gym.dynamics.model_file import LoadedFile, ModelFile
from residual_mppi_gym.dynamics.training import DynamicsTrainingConfig, TrainingHistory, train_dynamics
from residual_mppi_gym.errors import CorruptFileError, SpaceMismatchError
from residual_mppi_gym.nn.forward import activate_, tensor_version
from residual_mppi_gym.utils.registry import MODEL_FILE, registered
from residual_mppi_gym.utils.spaces import space_from_dict
from residual_mppi_gym.utils.torch_files import save_model

Tensor = torch.Tensor
Propagation = Literal["mean", "fixed"]
PROPAGATIONS: tuple[str, ...] = ("mean", "fixed")
FORMAT = "residual_mppi_gym.EnsembleDynamics/1"


@registered(MODEL_FILE)  # trust.model_class reads files of FORMAT's family with this class
class EnsembleDynamics(ModelFile):
    """``E`` MLP dynamics models of one architecture, predicting together.

    Example:
        >>> import gymnasium as gym, torch
        >>> space = gym.spaces.Box(-1.0, 1.0, (3,))
        >>> members = [MLPDynamics(space, gym.spaces.Box(-1.0, 1.0, (1,)), hidden=(8,)) for _ in range(4)]
        >>> ensemble = EnsembleDynamics(members)
        >>> next_obs, disagreement = ensemble.step_with_disagreement(torch.zeros(5, 3), torch.zeros(5, 1))
        >>> next_obs.shape, disagreement.shape
        (torch.Size([5, 3]), torch.Size([5]))

    Args:
        members: At least two :class:`MLPDynamics` of the same spaces, widths and activation
            (Box observations; a Dict model's codec is not supported here).
        propagation: ``"mean"`` or ``"fixed"`` (see the module docstring).

    Raises:
        ValueError: fewer than two members, members of different architectures, or an
            unknown propagation.
        SpaceMismatchError: members made for different spaces.
    """

    #: The planner's flag: states are observations (the planner rolls the observation rows).
    state_is_observation = True
    #: The file format tag (:func:`residual_mppi_gym.trust.model_class` picks this class for it).
    FORMAT = FORMAT
    FILE_FORMATS = (FORMAT,)

    def __init__(self, members: Sequence[MLPDynamics], propagation: Propagation = "mean") -> None:
        super().__init__()
        members = list(members)
        if len(members) < 2 or not all(isinstance(m, MLPDynamics) for m in members):
            got = [type(m).__name__ for m in members]
            raise ValueError(f"an EnsembleDynamics needs at least two MLPDynamics members, got {got}")
        first = members[0]
        if first.observation_codec is not None:
            raise ValueError("EnsembleDynamics members read Box observations; a Dict model's codec is not supported")
        for i, member in enumerate(members[1:], start=1):
            if (member.hidden, member.activation) != (first.hidden, first.activation) or member.observation_codec is not None:
                raise ValueError(
                    f"member {i} is hidden={member.hidden}, activation={member.activation!r}; member 0 is "
                    f"hidden={first.hidden}, activation={first.activation!r}: the members must share one architecture"
                )
            for name in ("observation_space", "action_space"):
                if getattr(member, name) != getattr(first, name):
                    raise SpaceMismatchError(
                        f"member {i}'s {name} is {getattr(member, name)}, member 0's is {getattr(first, name)}"
                    )
        if propagation not in PROPAGATIONS:
            raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
        self.members = nn.ModuleList(members)
        self.propagation: Propagation = propagation
        self.observation_space, self.action_space = first.observation_space, first.action_space
        self.n, self.m = first.n, first.m
        self.hidden, self.activation = first.hidden, first.activation
        self.extra: dict[str, Any] = {}
        #: The 99th percentile of the disagreement on the training data (:meth:`calibrate`), or ``None``.
        self.in_data_disagreement: float | None = None
        self._stack_key: tuple[Any, ...] | None = None
        self._stack: dict[str, Any] = {}
        self.eval()

    @property
    def size(self) -> int:
        """``E``, the number of members."""
        return len(self.members)

    # -- the StatefulDynamics interface (states are observations) --------------------------------
    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:  # noqa: D102
        return obs

    def observe(self, state: Tensor) -> Tensor:  # noqa: D102
        return state

    def step(self, state: Tensor, action: Tensor) -> Tensor:
        """``(N, n), (N, m) -> (N, n)``: the ensemble's next observations (its propagation)."""
        return self.step_with_disagreement(state, action)[0]

    def forward(self, obs: Tensor, action: Tensor) -> Tensor:
        """``(N, n), (N, m) -> (N, n)``: the ensemble's next observations, as :meth:`step`."""
        return self.step(obs, action)

    @torch.no_grad()
    def step_with_disagreement(self, state: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        """Next observations and each row's disagreement.

        Args:
            state: ``(N, n)`` observations.
            action: ``(N, m)`` actions.

        Returns:
            ``(N, n)`` next observations (in ``state``'s dtype) and ``(N,)`` disagreement
            ``d`` (float32; see the module docstring).
        """
        predictions = self.predict_members(state, action)  # (E, N, n) float32
        mean = predictions.mean(dim=0)
        scale = self._stacked()["obs_std"].mean(dim=0)  # (1, n)
        disagreement = (predictions.var(dim=0, unbiased=False) / scale.pow(2)).mean(dim=-1).sqrt()
        if self.propagation == "mean":
            nxt = mean
        else:
            rows = torch.arange(state.shape[0], device=state.device)
            nxt = predictions[rows % self.size, rows]
        return nxt.to(state.dtype), disagreement

    @torch.no_grad()
    def predict_members(self, obs: Tensor, action: Tensor) -> Tensor:
        """``(N, n), (N, m) -> (E, N, n)``: every member's next observations, float32, one ``bmm`` per layer."""
        p = self._stacked()
        x = obs.to(torch.float32)
        u = action.to(torch.float32)
        z = torch.cat(((x - p["obs_mean"]) / p["obs_std"], (u - p["act_mean"]) / p["act_std"]), dim=-1)  # (E, N, n+m)
        h = z
        last = len(p["weights"]) - 1
        for i, (weight, bias) in enumerate(zip(p["weights"], p["biases"], strict=True)):
            h = torch.baddbmm(bias, h, weight)
            if i < last:
                h = activate_(p["activations"][i], h)
        predictions: Tensor = x + h * p["delta_std"] + p["delta_mean"]
        return predictions

    def _stacked(self) -> dict[str, Any]:
        """The members' weights stacked ``(E, in, out)``, statistics ``(E, 1, ·)`` and activations, rebuilt when any changes."""
        tensors = [t for member in self.members for t in (*member.parameters(), *member.buffers())]
        key = tuple((id(t), t.data_ptr(), tensor_version(t)) for t in tensors)
        if key != self._stack_key:
            with torch.no_grad():
                members = cast(list[MLPDynamics], list(self.members))
                linears = [[layer for layer in member.net if isinstance(layer, nn.Linear)] for member in members]
                stack: dict[str, Any] = {
                    "weights": [
                        torch.stack([ls[i].weight.t() for ls in linears]).float().contiguous() for i in range(len(linears[0]))
                    ],
                    "biases": [torch.stack([ls[i].bias for ls in linears]).float().unsqueeze(1) for i in range(len(linears[0]))],
                    "activations": [layer for layer in members[0].net if not isinstance(layer, nn.Linear)],
                }
                for name in ("obs_mean", "obs_std", "act_mean", "act_std", "delta_mean", "delta_std"):
                    stack[name] = torch.stack([getattr(member, name) for member in self.members]).float().unsqueeze(1)
            self._stack, self._stack_key = stack, key
        return self._stack

    @torch.no_grad()
    def calibrate(self, dataset: TransitionDataset, quantile: float = 0.99) -> float:
        """Set and return :attr:`in_data_disagreement`: the ``quantile`` of the disagreement over ``dataset``'s transitions.

        What "in the data" looks like for this ensemble; the wrapper warns when the plan's
        disagreement is several times it (docs/do_no_harm.md).
        """
        arrays = dataset.arrays()
        if len(dataset) == 0:
            raise ValueError("cannot calibrate on an empty dataset")
        obs, act = torch.as_tensor(arrays["obs"]), torch.as_tensor(arrays["action"])
        values = torch.cat([self.step_with_disagreement(o, a)[1] for o, a in zip(obs.split(8192), act.split(8192), strict=True)])
        self.in_data_disagreement = float(torch.quantile(values.double(), quantile))
        return self.in_data_disagreement

    def scaled_error(self, pred: Tensor, target: Tensor) -> Tensor:
        """``(..., n), (..., n) -> (..., n)``: ``(x − x̂)/σ_x``, ``σ_x`` the members' mean ``obs_std`` (as a single model's)."""
        scale: Tensor = self._stacked()["obs_std"].mean(dim=0)[0]  # (n,)
        return (pred - target) / scale.to(pred.dtype)

    # -- files ------------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str], **extra: Any) -> None:
        """Save the members, the propagation, the spaces and ``extra`` metadata atomically (sealed).

        Args:
            path: Destination (``.pt``).
            **extra: JSON-able metadata to keep with the model (e.g. how it was trained).
        """
        kwargs = {
            "members": self.size,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "propagation": self.propagation,
        }
        calibration = {} if self.in_data_disagreement is None else {"in_data_disagreement": self.in_data_disagreement}
        save_model(path, self, FORMAT, kwargs, {**self.extra, **calibration, **extra})

    @classmethod
    def from_file(cls, file: LoadedFile) -> EnsembleDynamics:
        """:meth:`~residual_mppi_gym.dynamics.model_file.ModelFile.load`'s checks of an ``EnsembleDynamics`` file.

        Raises:
            CorruptFileError: kwargs that do not build an ``EnsembleDynamics`` (members, architecture, propagation).
            SpaceMismatchError: made for other spaces.
        """
        file.check_box_spaces()
        payload, path = file.payload, file.path
        obs_d, act_d, kwargs = payload["observation_space"], payload["action_space"], payload["kwargs"]
        try:
            if not isinstance(kwargs, dict):
                raise TypeError(f"kwargs should be a dict, got {type(kwargs).__name__}")
            count, propagation = kwargs["members"], kwargs["propagation"]
            shape = {"hidden": kwargs["hidden"], "activation": kwargs["activation"]}
            obs_space, act_space = space_from_dict(obs_d), space_from_dict(act_d)
            members = [MLPDynamics(obs_space, act_space, **shape) for _ in range(int(count))]
            ensemble = cls(members, propagation=propagation)
        except (KeyError, TypeError, ValueError) as exc:
            raise CorruptFileError(f"{path}: its kwargs {kwargs} do not build an EnsembleDynamics ({exc})") from exc
        extra = payload.get("extra", {})
        calibration = extra.get("in_data_disagreement") if isinstance(extra, dict) else None
        ensemble.in_data_disagreement = float(calibration) if isinstance(calibration, (int, float)) else None
        return ensemble

    def __repr__(self) -> str:
        return f"EnsembleDynamics(members={self.size}, hidden={self.hidden}, propagation={self.propagation!r})"


@dataclasses.dataclass
class EnsembleHistory:
    """How each member of an ensemble was trained.

    Attributes:
        members: Each member's :class:`~residual_mppi_gym.dynamics.training.TrainingHistory`.
        episodes: Each member's bootstrap resample: the source episode ids it trained on (with repeats).
    """

    members: list[TrainingHistory]
    episodes: list[list[int]]


def bootstrap_episodes(dataset: TransitionDataset, rng: np.random.Generator) -> tuple[TransitionDataset, list[int]]:
    """A resample of ``dataset``'s episodes with replacement (as many as it holds), as a new dataset.

    Whole episodes are resampled, so every multi-step window of the copy is a window of the data.

    Returns:
        The new dataset and the source episode ids drawn, in order.
    """
    arrays = dataset.arrays()
    ids = dataset.episode_ids()
    drawn = rng.choice(ids, size=len(ids), replace=True)
    by_episode = {int(e): np.flatnonzero(arrays["episode"] == e) for e in ids}
    size = sum(len(by_episode[int(e)]) for e in drawn)  # the resample may hold more rows than the data: keep them all
    copy = TransitionDataset(dataset.observation_space, dataset.action_space, capacity=max(1, size))
    for episode in drawn:
        rows = by_episode[int(episode)]
        for j, i in enumerate(rows):
            last = j == len(rows) - 1
            copy.add(
                arrays["obs"][i], arrays["action"][i], arrays["next_obs"][i], float(arrays["reward"][i]),
                bool(arrays["terminated"][i]), bool(arrays["truncated"][i]) or (last and not arrays["terminated"][i]),
            )  # fmt: skip
    return copy, [int(e) for e in drawn]


def train_ensemble(
    dataset: TransitionDataset,
    members: int = 5,
    config: DynamicsTrainingConfig | None = None,
    *,
    hidden: Sequence[int] = (256, 256, 256, 256),
    activation: str = "mish",
    propagation: Propagation = "mean",
    bootstrap: bool = True,
    seed: int = 0,
) -> tuple[EnsembleDynamics, EnsembleHistory]:
    """Train ``members`` MLP models, each on its own bootstrap resample of the episodes, into an ensemble.

    Each member is trained by :func:`~residual_mppi_gym.dynamics.training.train_dynamics` (the
    multi-step loss, early stopping on its own held-out episodes) from its own initial weights
    (``torch.manual_seed(seed + e)``) and window sampling seed (``config.seed + e``).

    Args:
        dataset: The transitions (Box observations).
        members: ``E ≥ 2``.
        config: Training settings of every member.
        hidden: Hidden widths of every member.
        activation: The members' activation.
        propagation: The ensemble's propagation.
        bootstrap: Resample episodes per member (``False``: every member on all the data, which
            leaves only the initial weights and the window order to differ).
        seed: Seed of the resampling and of the members' initial weights.

    Returns:
        The ensemble and an :class:`EnsembleHistory`.
    """
    if isinstance(members, bool) or not isinstance(members, int) or members < 2:
        raise ValueError(f"members must be an integer >= 2, got {members!r}")
    config = config or DynamicsTrainingConfig()
    rng = np.random.default_rng(seed)
    models: list[MLPDynamics] = []
    histories: list[TrainingHistory] = []
    drawn: list[list[int]] = []
    for e in range(members):
        data, episodes = bootstrap_episodes(dataset, rng) if bootstrap else (dataset, [int(i) for i in dataset.episode_ids()])
        torch.manual_seed(seed + e)
        model = MLPDynamics(dataset.observation_space, dataset.action_space, hidden=hidden, activation=activation)
        histories.append(train_dynamics(model, data, dataclasses.replace(config, seed=config.seed + e)))
        models.append(model)
        drawn.append(episodes)
    ensemble = EnsembleDynamics(models, propagation=propagation)
    ensemble.calibrate(dataset)
    return ensemble, EnsembleHistory(histories, drawn)


__all__ = ["EnsembleDynamics", "EnsembleHistory", "bootstrap_episodes", "train_ensemble"]
