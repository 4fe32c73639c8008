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


@pytest.fixture
def one_thread():
    """Small nets train fastest on one thread (and the machine's other core may be busy); restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
