import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MUJOCO_GL", "egl")
torch.set_num_threads(min(2, torch.get_num_threads()))


@pytest.fixture(scope="session")
def pendulum_sac():
    """The shipped Pendulum SAC prior."""
    from residual_mppi_gym.assets import load_prior

    return load_prior("pendulum_sac")
