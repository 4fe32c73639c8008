"""``SplitStateDynamics``: the paper's split-state racing model (Appendix E, "Splitting State Space").

The racetrack observation (:mod:`~residual_mppi_gym.racing.layout`) is the car's
*dynamic state* (columns 0–8) followed by *map features* (9–18). Only the car's motion is
learned: an MLP predicts the next dynamic state, and the known map
(:meth:`~residual_mppi_gym.racing.track.Track.features_and_station`) computes the
map features from it, exactly as the env does. The previous-action columns (7–8) of the next
state *are* the action, so they are copied, not learned.

What the network sees (``frame="body"``, the default): the car's motion does not depend on
where it is or which way it points, so the inputs are speed, lateral speed, yaw rate, the
previous action and the action (plus, with ``history=h``, the ``h`` past states expressed in
the current body frame), and the outputs are the normalised change
``(dx, dy, dψ, Δv, Δv_lat, Δω)`` with the displacement ``(dx, dy)`` in the car's body frame,
rotated back to the world by the current heading. ``frame="world"`` is the naive design
(absolute x, y, cos ψ, sin ψ in, world-frame displacement out), kept for comparison.

The model is stateful (:class:`~residual_mppi_gym.types.StatefulDynamics`) like
:class:`~residual_mppi_gym.racing.model.KinematicCarModel`: a state row is
``[dynamic state (9), station (1), h past dynamic states (9 each, newest first)]``; the
station of the last projection keeps the next one in a window around it (parts of the loop
pass 15 m apart). It trains with :func:`~residual_mppi_gym.dynamics.train_dynamics` (the
multi-step loss on the dynamic state, via :meth:`SplitStateDynamics.rollout_errors`) and
fine-tunes with :class:`~residual_mppi_gym.wrappers.finetune.OnlineDynamicsFinetuner`.

File format ``residual_mppi_gym.SplitStateDynamics/1``: ``torch.save`` of a dict (weights
only) with the constructor parameters, the spaces, the observation layout and the track's
name, fingerprint and geometry (its vertices and half-widths), all checked on load. The map a
file was made for is compared by geometry, within :data:`~residual_mppi_gym.racing.map_record.MAP_TOLERANCE`
(:mod:`~residual_mppi_gym.racing.map_record`): the centre line is
rebuilt from highway-env's road on every machine, and the last bits of its floating-point
arithmetic differ between CPUs (the shipped model, made on an Intel CPU, had another rounded
fingerprint on an AMD one). Files without a geometry (older ones) are compared by fingerprint.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import torch

from residual_mppi_gym.dynamics.dataset import TransitionDataset, WindowBatch
from residual_mppi_gym.dynamics.mlp import _ACTIVATIONS, mlp_stack
from residual_mppi_gym.dynamics.model_file import LoadedFile, ModelFile
from residual_mppi_gym.errors import CorruptFileError, SpaceMismatchError
from residual_mppi_gym.nn import mlp_forward
from residual_mppi_gym.priors.base import require_box
from residual_mppi_gym.racing import layout
from residual_mppi_gym.racing.config import RacetrackConfig
from residual_mppi_gym.racing.map_record import MAP_TOLERANCE, map_difference, track_fingerprint, track_geometry
from residual_mppi_gym.utils.registry import MODEL_FILE, registered
from residual_mppi_gym.utils.spaces import space_from_dict
from residual_mppi_gym.utils.torch_files import save_model

Tensor = torch.Tensor
FORMAT = "residual_mppi_gym.SplitStateDynamics/1"
FRAMES = ("body", "world")
#: Components of the predicted change and of the training error.
ERROR_COLUMNS = ("x", "y", "heading", "speed", "lateral_speed", "yaw_rate")
_S = layout.STATE_DIM
_MOTION = [layout.SPEED, layout.LATERAL_SPEED, layout.YAW_RATE]
_PREV = [layout.PREV_THROTTLE, layout.PREV_STEERING]
#: Largest plausible move between two consecutive observations [m] (40 m/s for 0.25 s, and margin).
_REACH = 15.0


def _racetrack_config(env: gym.Env) -> RacetrackConfig:
    """The configuration of a :class:`~residual_mppi_gym.racing.env.RacetrackEnv` (or of the one a wrapper wraps)."""
    config = getattr(env.unwrapped, "config", None)
    if not isinstance(config, RacetrackConfig):
        raise TypeError(f"expected a RacetrackEnv (or a wrapper of one), got {type(env.unwrapped).__name__}")
    return config


def _heading_change(cos_a: Tensor, sin_a: Tensor, cos_b: Tensor, sin_b: Tensor) -> Tensor:
    """``b − a`` wrapped to (−π, π] from cos/sin pairs."""
    return torch.atan2(sin_b * cos_a - cos_b * sin_a, cos_b * cos_a + sin_b * sin_a)


@registered(MODEL_FILE)  # trust.model_class reads files of FORMAT's family with this class
class SplitStateDynamics(ModelFile):
    """Learned car motion (MLP) + the known map, for the racetrack env.

    Example:
        >>> import gymnasium as gym, torch
        >>> env = gym.make("residual_mppi_gym.envs:Racetrack-v0")
        >>> model = SplitStateDynamics.for_env(env, hidden=(32, 32))
        >>> obs, _ = env.reset(seed=0)
        >>> state = model.initial_state(torch.as_tensor(obs[None]), env)
        >>> state.shape, model.observe(model.step(state, torch.zeros(1, 2))).shape
        (torch.Size([1, 10]), torch.Size([1, 19]))

    Args:
        observation_space: The env's Box of ``layout.OBS_DIM`` columns (no opponent).
        action_space: The env's Box of (throttle, steering).
        track: Name of the known map (``RacetrackConfig.track``).
        hidden: Hidden layer widths.
        activation: ``"mish"``, ``"relu"``, ``"silu"``, ``"tanh"`` or ``"elu"``.
        history: ``h``, past dynamic states the network reads besides the current one (the
            paper's "historical observations"; their previous-action columns carry the past
            actions). ``0`` (default): the racetrack cars are Markov in the observed state.
        frame: ``"body"`` (translation/rotation invariant inputs, body-frame displacement)
            or ``"world"`` (absolute pose in, world-frame displacement out).
        window: Half-size [m] of the projection window around the carried station
            (the env's ``search_window``).

    Attributes:
        context: ``h``: transitions before each training window read as history.
        state_dim: Columns of a model state, ``10 + 9h``.
    """

    #: The file format tag this class writes (trust.model_class picks it by its family).
    FORMAT: ClassVar[str] = FORMAT
    FILE_FORMATS = (FORMAT,)
    FILE_ENTRIES = ("kwargs", "observation_space", "action_space", "observation_columns", "track_fingerprint", "state_dict")

    # The normalization buffers (register_buffer in __init__).
    input_mean: Tensor
    input_std: Tensor
    delta_mean: Tensor
    delta_std: Tensor
    error_mean: Tensor
    error_std: Tensor

    def __init__(
        self,
        observation_space: gym.Space[Any],
        action_space: gym.Space[Any],
        track: str = "racetrack",
        hidden: Sequence[int] = (256, 256, 256),
        activation: str = "mish",
        history: int = 0,
        frame: str = "body",
        window: float = 20.0,
    ) -> None:
        super().__init__()
        from residual_mppi_gym.racing.env import get_track

        self.observation_space = require_box(observation_space, "model observation space")
        if self.observation_space.shape != (layout.OBS_DIM,):
            raise SpaceMismatchError(
                f"expected the racetrack observation of {layout.OBS_DIM} columns (layout.OBS_COLUMNS, no opponent), "
                f"got shape {self.observation_space.shape}; the split model cannot predict opponent columns"
            )
        self.action_space = require_box(action_space, "model action space")
        if self.action_space.shape != (2,):
            raise SpaceMismatchError(f"expected (throttle, steering) actions of shape (2,), got {self.action_space.shape}")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(_ACTIVATIONS)}, got {activation!r}")
        if not hidden or any(int(h) < 1 for h in hidden):
            raise ValueError(f"hidden must be a non-empty sequence of positive widths, got {hidden!r}")
        if isinstance(history, bool) or not isinstance(history, int) or history < 0:
            raise ValueError(f"history must be an integer >= 0, got {history!r}")
        if frame not in FRAMES:
            raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
        if not (math.isfinite(window) and window > 0):
            raise ValueError(f"window must be a positive number of metres, got {window!r}")
        self.track_name, self.track = track, get_track(track)
        self.hidden, self.activation = tuple(int(h) for h in hidden), activation
        self.history, self.frame, self.window = history, frame, float(window)
        self.context, self.state_dim = history, _S + 1 + history * _S
        n_in = (5 if frame == "body" else _S) + 2 + history * _S
        n_out = len(ERROR_COLUMNS)
        self.net = mlp_stack(n_in, self.hidden, n_out, activation)
        for name, size in (("input", n_in), ("delta", n_out), ("error", n_out)):
            self.register_buffer(f"{name}_mean", torch.zeros(size))
            self.register_buffer(f"{name}_std", torch.ones(size))
        self._record: list[Tensor] = []
        self.eval()

    @classmethod
    def for_env(cls, env: gym.Env, **kwargs: Any) -> SplitStateDynamics:
        """A model for a :class:`~residual_mppi_gym.racing.env.RacetrackEnv` (or a wrapper): its spaces, track, window."""
        config = _racetrack_config(env)
        kwargs = {"track": config.track, "window": config.search_window, **kwargs}
        return cls(env.observation_space, env.action_space, **kwargs)

    # -- the learned part -----------------------------------------------------------------
    def _inputs(self, current: Tensor, action: Tensor, past: Tensor | None) -> Tensor:
        """``(N, 9), (N, 2), (N, h, 9) -> (N, n_in)`` raw network inputs."""
        past = past if self.history else None  # a model without history reads none
        if self.history and past is None:
            raise ValueError(f"expected past states of shape (N, {self.history}, {_S}), got None")
        if self.frame == "world":
            parts = [current, action]
            if past is not None:
                parts.append(past.reshape(past.shape[0], -1))
            return torch.cat(parts, dim=-1)
        parts = [current[:, _MOTION], current[:, _PREV], action]
        if past is not None:
            c, s = current[:, None, layout.COS_HEADING], current[:, None, layout.SIN_HEADING]
            rel_x, rel_y = past[..., layout.X] - current[:, None, layout.X], past[..., layout.Y] - current[:, None, layout.Y]
            pc, ps = past[..., layout.COS_HEADING], past[..., layout.SIN_HEADING]
            body = [c * rel_x + s * rel_y, -s * rel_x + c * rel_y, c * pc + s * ps, c * ps - s * pc]
            rest = past[..., _MOTION + _PREV]
            parts.append(torch.cat([torch.stack(body, dim=-1), rest], dim=-1).reshape(past.shape[0], -1))
        return torch.cat(parts, dim=-1)

    def _targets(self, current: Tensor, following: Tensor) -> Tensor:
        """``(N, 9), (N, 9) -> (N, 6)`` raw change ``(dx, dy, dψ, Δv, Δv_lat, Δω)`` (dx, dy in the model's frame)."""
        dx, dy = following[:, layout.X] - current[:, layout.X], following[:, layout.Y] - current[:, layout.Y]
        c, s = current[:, layout.COS_HEADING], current[:, layout.SIN_HEADING]
        if self.frame == "body":
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        dpsi = _heading_change(c, s, following[:, layout.COS_HEADING], following[:, layout.SIN_HEADING])
        return torch.cat([torch.stack([dx, dy, dpsi], dim=1), following[:, _MOTION] - current[:, _MOTION]], dim=1)

    def forward(self, current: Tensor, action: Tensor, past: Tensor | None = None) -> Tensor:
        """Next dynamic states: ``(N, 9)`` states, ``(N, 2)`` actions, ``(N, h, 9)`` past states -> ``(N, 9)``.

        The previous-action columns of the result are the (clipped) action itself.
        """
        dtype = current.dtype
        param = self.input_mean.dtype
        x, u = current.to(param), action.to(param).clamp(-1.0, 1.0)
        if self.history:
            if past is None or past.shape[1:] != (self.history, _S):
                got = None if past is None else tuple(past.shape)
                raise ValueError(f"expected past states of shape (N, {self.history}, {_S}), got {got}")
            past = past.to(param)
        z = (self._inputs(x, u, past) - self.input_mean) / self.input_std
        delta = mlp_forward(self.net, z) * self.delta_std + self.delta_mean  # blocked; bf16 under precision("bf16")
        dx, dy, dpsi = delta[:, 0], delta[:, 1], delta[:, 2]
        c, s = x[:, layout.COS_HEADING], x[:, layout.SIN_HEADING]
        if self.frame == "body":
            dx, dy = c * dx - s * dy, s * dx + c * dy
        cd, sd = torch.cos(dpsi), torch.sin(dpsi)
        pose = torch.stack([x[:, layout.X] + dx, x[:, layout.Y] + dy, c * cd - s * sd, s * cd + c * sd], dim=1)
        return torch.cat([pose, x[:, _MOTION] + delta[:, 3:], u], dim=1).to(dtype)

    def state_error(self, pred: Tensor, target: Tensor) -> Tensor:
        """``(..., 9), (..., 9) -> (..., 6)`` raw errors: x, y [m], heading [rad], speed, lateral speed [m/s], yaw rate."""
        heading = _heading_change(
            target[..., layout.COS_HEADING], target[..., layout.SIN_HEADING],
            pred[..., layout.COS_HEADING], pred[..., layout.SIN_HEADING],
        )  # fmt: skip
        columns = [layout.X, layout.Y, *_MOTION]
        rest = pred[..., columns] - target[..., columns]
        return torch.cat([rest[..., :2], heading[..., None], rest[..., 2:]], dim=-1)

    def _split_window(self, batch: WindowBatch) -> tuple[Tensor, Tensor | None, Tensor, Tensor]:
        """``(current (B, 9), past (B, h, 9) newest first, actions (B, H, 2), targets (B, H, 9))`` of ``h + H``-step windows."""
        h = self.history
        states = torch.cat([batch.obs[:, None, :_S], batch.next_obs[..., :_S]], dim=1)  # s_0 … s_{h+H}
        if states.shape[1] < h + 2:
            raise ValueError(f"expected windows of at least history + 1 = {h + 1} steps, got {states.shape[1] - 1}")
        past = states[:, :h].flip(1) if h else None
        return states[:, h], past, batch.actions[:, h:], states[:, h + 1 :]

    def rollout_errors(self, batch: WindowBatch) -> Tensor:
        """Scaled open-loop errors ``(B, H, 6)`` over windows of ``context + H`` transitions.

        The first :attr:`context` transitions of each window are the history; the model is
        then rolled ``H`` steps on its own predictions and compared with the data, each error
        component divided by ``error_std`` (the spread of its one-step change in the data).
        What :func:`~residual_mppi_gym.dynamics.training.multi_step_loss` minimises.
        """
        current, past, actions, targets = self._split_window(batch)
        errors = []
        for t in range(actions.shape[1]):
            following = self(current, actions[:, t], past)
            errors.append(self.state_error(following, targets[:, t].to(following.dtype)) / self.error_std)
            if past is not None:  # (h > 0)
                past = torch.cat([current[:, None], past[:, :-1]], dim=1)
            current = following
        return torch.stack(errors, dim=1)

    @torch.no_grad()
    def fit_normalization(self, dataset: TransitionDataset, min_std: float = 1e-6) -> None:
        """Set the input, output and error statistics from ``dataset``'s transitions (std floored at ``min_std``)."""
        self.check_dataset(dataset)
        starts = dataset.window_starts(self.history + 1)
        if len(starts) == 0:
            raise ValueError(f"cannot fit normalisation: no window of {self.history + 1} steps in {len(dataset)} transitions")
        current, past, actions, targets = self._split_window(dataset.windows(starts, self.history + 1))
        current, following = current.double(), targets[:, 0].double()
        stats = {
            "input": self._inputs(current, actions[:, 0].double().clamp(-1, 1), None if past is None else past.double()),
            "delta": self._targets(current, following),
        }
        world = self.state_error(following, current)  # the one-step change in metres, radians, m/s
        stats["error"] = world
        for name, values in stats.items():
            getattr(self, f"{name}_mean").copy_(values.mean(0))
            getattr(self, f"{name}_std").copy_(values.std(0).clamp(min=min_std))
        self.error_mean.zero_()

    def check_dataset(self, dataset: TransitionDataset) -> None:
        """Raise ``SpaceMismatchError`` unless the dataset holds this model's observations and actions."""
        if dataset.observation_codec is not None or dataset.observation_space.shape != self.observation_space.shape:
            raise SpaceMismatchError(
                f"the dataset holds observations of shape {dataset.observation_space.shape}, the split model reads "
                f"{self.observation_space.shape} (layout.OBS_COLUMNS)"
            )
        if dataset.action_space.shape != self.action_space.shape:
            raise SpaceMismatchError(f"the dataset holds actions of shape {dataset.action_space.shape}, expected (2,)")

    # -- the planner's interface (StatefulDynamics) ---------------------------------------
    def initial_state(self, obs: Tensor, env: Any | None = None) -> Tensor:
        """``(B, 19)`` observations -> ``(B, state_dim)`` states.

        The station comes from the env when one is given (``env.unwrapped.station``, one row),
        else from a search of the whole loop (exact within ``track.clearance`` of the centre
        line). With ``history``, the past states are those of the observations given to the
        previous calls (one call per env step, as the planner does), padded with the oldest
        one at an episode's start (a reset is recognised by a jump in position or a zero
        previous action).
        """
        if obs.ndim != 2 or obs.shape[1] < _S:
            raise ValueError(f"expected observations of shape (B, {layout.OBS_DIM}), got {tuple(obs.shape)}")
        current = obs[:, :_S]
        station = getattr(getattr(env, "unwrapped", None), "station", None) if env is not None else None
        if station is not None and obs.shape[0] == 1:
            station = torch.full((1,), float(station), dtype=obs.dtype, device=obs.device)
        else:
            station = self.track.features_and_station(current)[1]
        parts = [current, station[:, None]]
        if self.history:
            parts.append(self._remember(current).reshape(obs.shape[0], -1))
        return torch.cat(parts, dim=1)

    def _remember(self, current: Tensor) -> Tensor:
        """Record ``current`` and return the ``(B, h, 9)`` past states, newest first."""
        record = self._record
        if record and record[-1].shape == current.shape and torch.equal(record[-1], current):
            record.pop()  # the same observation again: not a new step
        new_episode = (
            not record
            or record[-1].shape != current.shape
            or bool((current[:, _PREV] == 0).all())
            or bool(((current[:, :2] - record[-1][:, :2]).norm(dim=1) > _REACH).any())
        )
        if new_episode:
            record.clear()
        past = record[-self.history :][::-1]
        past = past + [past[-1] if past else current] * (self.history - len(past))
        record.append(current.clone())
        del record[: -self.history - 1]
        return torch.stack(past, dim=1)

    def step(self, state: Tensor, action: Tensor) -> Tensor:
        """``(N, state_dim)`` states, ``(N, 2)`` actions -> next states."""
        current, station = state[:, :_S], state[:, _S]
        past = state[:, _S + 1 :].reshape(state.shape[0], self.history, _S) if self.history else None
        following = self(current, action, past)
        _, station = self.track.features_and_station(following, station, self.window)
        parts = [following, station[:, None]]
        if past is not None:  # (h > 0)
            parts.append(torch.cat([current[:, None], past[:, :-1]], dim=1).reshape(state.shape[0], -1))
        return torch.cat(parts, dim=1)

    def observe(self, state: Tensor) -> Tensor:
        """``(N, state_dim)`` states -> ``(N, 19)`` observations: the state and the map's features."""
        return self.track.observe(state[:, :_S], state[:, _S], self.window)

    # -- files ----------------------------------------------------------------------------
    def _kwargs(self) -> dict[str, Any]:
        return {"track": self.track_name, "hidden": list(self.hidden), "activation": self.activation,
                "history": self.history, "frame": self.frame, "window": self.window}  # fmt: skip

    def save(self, path: str | os.PathLike[str], **extra: Any) -> None:
        """Save parameters, weights, normalisation, spaces, layout and track, atomically.

        Args:
            path: Destination (``.pt``).
            **extra: JSON-able metadata to keep with the model.
        """
        save_model(
            path,
            self,
            FORMAT,
            self._kwargs(),
            extra,
            observation_columns=list(layout.OBS_COLUMNS),
            track_fingerprint=track_fingerprint(self.track),
            track_geometry=track_geometry(self.track),
        )

    @classmethod
    def from_file(cls, file: LoadedFile) -> SplitStateDynamics:
        """:meth:`~residual_mppi_gym.dynamics.model_file.ModelFile.load`'s checks of a ``SplitStateDynamics`` file.

        ``env``, if given, is a racetrack env the model must fit (spaces and track name).

        Raises:
            CorruptFileError: kwargs that are not a dict or do not build a ``SplitStateDynamics``.
            SpaceMismatchError: made for other spaces, another observation layout or another track.
        """
        payload, path, env = file.payload, file.path, file.env
        if not isinstance(payload["kwargs"], dict):
            raise CorruptFileError(f"{path}: kwargs should be a dict, got {type(payload['kwargs']).__name__}")
        columns, kwargs = list(payload["observation_columns"]), dict(payload["kwargs"])
        if columns != list(layout.OBS_COLUMNS):
            raise SpaceMismatchError(
                f"model {path} was made for the observation columns {columns}, "
                f"expected layout.OBS_COLUMNS {list(layout.OBS_COLUMNS)}"
            )
        if env is not None and _racetrack_config(env).track != kwargs.get("track"):
            got = _racetrack_config(env).track
            raise SpaceMismatchError(f"model {path} was made for track {kwargs.get('track')!r}, got {got!r}")
        file.check_box_spaces()
        try:
            model = cls(space_from_dict(payload["observation_space"]), space_from_dict(payload["action_space"]), **kwargs)
        except TypeError as exc:
            raise CorruptFileError(f"{path}: its kwargs {kwargs} do not build a SplitStateDynamics ({exc})") from exc
        if "track_geometry" in payload:
            difference = map_difference(model.track, payload["track_geometry"])
            if not difference <= MAP_TOLERANCE:
                raise SpaceMismatchError(
                    f"model {path} was made for another version of track {model.track_name!r}: this machine's map lies "
                    f"up to {difference:.3g} m from the file's (tolerance {MAP_TOLERANCE} m; fingerprint "
                    f"{payload['track_fingerprint']}, this map's is {track_fingerprint(model.track)})"
                )
        elif track_fingerprint(model.track) != payload["track_fingerprint"]:
            raise SpaceMismatchError(
                f"model {path} was made for another version of track {model.track_name!r} "
                f"(fingerprint {payload['track_fingerprint']}, this map's is {track_fingerprint(model.track)})"
            )
        return model

    def __repr__(self) -> str:
        return (f"SplitStateDynamics(track={self.track_name!r}, frame={self.frame!r}, history={self.history}, "
                f"hidden={self.hidden})")  # fmt: skip
