"""Guarantees of docs/guarantees.md that no other test module checks: determinism across processes and threads."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import torch
    torch.set_num_threads(int(sys.argv[1]))
    import gymnasium as gym
    from residual_mppi_gym import MPPIConfig, ResidualMPPIWrapper
    from residual_mppi_gym.assets import load_dynamics, load_prior
    from residual_mppi_gym.tasks import get_task

    task = get_task("halfcheetah")
    env = ResidualMPPIWrapper(task.make_env(), load_prior("halfcheetah_sac"), task.addon_reward,
                              load_dynamics("halfcheetah_mlp"), config=MPPIConfig(horizon=2, samples=256, noise_std=0.3))
    env.reset(seed=5)
    actions = [env.step(env.action_space.sample())[4]["executed_action"].tolist() for _ in range(6)]
    print(json.dumps(actions))
    """
)


def test_seeded_runs_are_bit_identical_across_processes_and_thread_counts():
    runs = []
    for threads in (1, 2, 1):
        out = subprocess.run([sys.executable, "-c", SCRIPT, str(threads)], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr[-3000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert runs[0] == runs[2], "two processes with the same seed and threads planned differently"
    assert runs[0] == runs[1], "1 and 2 torch threads planned differently"
