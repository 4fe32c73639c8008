"""The racing add-on of the paper's GTS experiment (Appendix E) on the racetrack observation.

``r_R = −c·ReLU(d_center² − d_map²)``: zero while the car's centre is on the tarmac, about
``−2c·d_map·(|d_center| − d_map)`` just beyond the edge. Both distances are read from the observation
*reached*, ``next_obs`` (see :mod:`residual_mppi_gym.envs.racetrack.layout`): column 9
``d_center`` (signed distance from the centre line [m]) and column 10 ``half_width``
(``d_map`` [m]).

**The weight.** The paper uses ``c = 10⁶`` for GT Sophy in GTS. Here the default is
``c = 100`` per m²: on this 10 m wide track (``d_map`` = 5 m) a car 0.1 m beyond the edge
(``d² − d_map²`` ≈ 1 m²) pays 100 per step, and 1 m beyond (11 m²) 1,100, against a basic
reward of at most ~8 m of progress per step (40 m/s at 5 Hz) and a planning term
``ω'·log π`` whose spread between the prior's samples is a few tens (``ω'`` = 3). So any
on-course sample outweighs an off-course one, as with the paper's weight, while sums over a
horizon stay well inside float32 precision (at ``10⁶`` a 15-step rollout 3 m into the run-off
reaches ~6·10⁸, where differences below ~50 are lost).
"""

from __future__ import annotations

import torch

from residual_mppi_gym.envs.racetrack.layout import D_CENTER, HALF_WIDTH

Tensor = torch.Tensor


class OffCoursePenalty:
    """``r_R = −c·ReLU(d_center² − d_map²)`` of the observation reached, ``(N, n) -> (N,)``.

    Args:
        weight: ``c`` [1/m²].
        d_center_index: Column of ``d_center`` in the observation.
        half_width_index: Column of ``d_map`` (the track half-width) in the observation.

    Example:
        >>> r = OffCoursePenalty(weight=100.0)
        >>> next_obs = torch.zeros(3, 19)
        >>> next_obs[:, 10] = 5.0
        >>> next_obs[:, 9] = torch.tensor([4.0, -5.0, -6.0])
        >>> r(next_obs, torch.zeros(3, 2), next_obs)
        tensor([    0.,     0., -1100.])
    """

    def __init__(self, weight: float = 100.0, d_center_index: int = D_CENTER, half_width_index: int = HALF_WIDTH) -> None:
        if not weight >= 0:
            raise ValueError(f"weight must be non-negative, got {weight!r}")
        self.weight = float(weight)
        self.d_center_index, self.half_width_index = int(d_center_index), int(half_width_index)

    def __call__(self, obs: Tensor, action: Tensor, next_obs: Tensor) -> Tensor:  # noqa: D102
        d_center = next_obs[:, self.d_center_index]
        d_map = next_obs[:, self.half_width_index]
        return self.weight * torch.clamp(d_map**2 - d_center**2, max=0.0)  # = −c·ReLU(d² − d_map²), no −0

    def __repr__(self) -> str:
        return f"OffCoursePenalty(weight={self.weight})"


#: The racing add-on with the default weight.
OFF_COURSE_PENALTY = OffCoursePenalty()
