"""``residual-mppi tune --env-id``: a user env outside the presets, its parts by flag, imports gated by --trusted (issue 41).

And the command line in its own words: every library phrase a command can reach (``trusted=True``, ``algo=``,
``addon_reward=``, ...) comes out as the flag that sets it (``utils.cli_args.CLI_WORDS``).
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
import textwrap
from pathlib import Path

import pytest

from residual_mppi_gym.cli import main
from residual_mppi_gym.utils.cli_args import CLI_WORDS, cli_words

ROOT = Path(__file__).resolve().parents[1] / "residual_mppi_gym"

#: A user's own module: an env the package knows nothing about, registered on import, its model and rewards.
USER_MODULE = textwrap.dedent(
    '''
    import gymnasium as gym
    import numpy as np


    class Line(gym.Env):
        """x' = x + 0.1 u on a line; the env's reward -x'^2."""

        observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x = self.np_random.uniform(-1, 1, (1,)).astype(np.float32)
            return self.x.copy(), {}

        def step(self, action):
            self.x = np.clip(self.x + 0.1 * np.asarray(action, np.float32), -10, 10).astype(np.float32)
            return self.x.copy(), float(-self.x[0] ** 2), False, False, {}


    gym.register("UserLine-v0", entry_point=Line, max_episode_steps=20)


    def line_model(obs, action):
        return obs + 0.1 * action


    def push_right(obs, action, next_obs):
        return next_obs[:, 0]


    def env_reward(obs, action, next_obs):
        return -next_obs[:, 0] ** 2
    '''
)

#: Library words that must never reach a command line's error.
LIBRARY_WORDS = re.compile(r"trusted=True|algo=|addon_reward=|basic_reward=|dynamics=|prior=|simulator=True|study_name")


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """The user's module on ``sys.path`` and an SB3 SAC trained briefly on its env, saved as a user would."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    folder = tmp_path_factory.mktemp("user")
    (folder / "my_line_env.py").write_text(USER_MODULE)
    sys.path.insert(0, str(folder))
    try:
        import my_line_env  # noqa: F401 - registers UserLine-v0

        sac = SAC("MlpPolicy", gym.make("UserLine-v0"), learning_starts=50, policy_kwargs={"net_arch": [16, 16]}, seed=0)
        sac.learn(100)
        sac.save(folder / "line_sac")
        yield folder
    finally:
        sys.path.remove(str(folder))
        sys.modules.pop("my_line_env", None)


def run(argv):
    """``(exit status, stdout, stderr)`` of ``residual-mppi ARGV`` in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    return code, out.getvalue(), err.getvalue()


QUICK = ["--trials", "2", "--episode-steps", "5", "--seeds", "0", "--no-progress", "--base", "MPPIConfig(horizon=2, samples=8)"]


def user_line(user, *extra, prior=True, trusted=True):
    parts = ["tune", "--env-id", "my_line_env:UserLine-v0", *QUICK, *extra]
    if prior:
        parts += ["--prior", str(user / "line_sac.zip"), "--algo", "SAC"]
    return parts + (["--trusted"] if trusted else [])


def test_tune_a_user_env_by_flags(user, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    parts = ["--addon", "my_line_env:push_right", "--basic", "my_line_env:env_reward", "--dynamics", "my_line_env:line_model"]
    code, out, err = run(user_line(user, *parts, "--holdout-seeds", "5"))
    assert code == 0, err
    assert out.startswith("env: my_line_env:UserLine-v0; objective: total")  # --basic given: the full task
    assert "best config:\nMPPIConfig(horizon=2, samples=8, " in out
    assert "hand-picked" in out.split("held-out seeds [5]")[1]  # the comparison on the held-out seed ran
    stored = list((tmp_path / "runs" / "tune").glob("UserLine-v0-*.db"))  # the default study file: one per env and parts
    assert len(stored) == 1
    code, out, _ = run(user_line(user, *parts[:2], *parts[4:]))  # other parts (no --basic): another default file
    assert code == 0 and "objective: tradeoff" in out
    assert len(list((tmp_path / "runs" / "tune").glob("UserLine-v0-*.db"))) == 2


def test_swapped_rewards_are_one_warning_line_in_flags(user, tmp_path, monkeypatch):
    """``--addon`` given the env's reward and ``--basic`` the add-on: one warning line, in flags."""
    monkeypatch.chdir(tmp_path)
    swapped = ["--addon", "my_line_env:env_reward", "--basic", "my_line_env:push_right", "--dynamics", "my_line_env:line_model"]
    code, _, err = run(user_line(user, *swapped))
    assert code == 0, err
    said = [line for line in err.splitlines() if line.startswith("residual-mppi tune: warning: ")]
    assert len(said) == 1 and "--addon and --basic look swapped" in said[0], err
    assert "--basic is the env's own reward" in said[0] and "addon_reward" not in said[0] and "basic_reward" not in said[0]
    assert "ResidualMPPIWarning" not in err  # not Python's form, with its file and line
    right = ["--addon", "my_line_env:push_right", "--basic", "my_line_env:env_reward", "--dynamics", "my_line_env:line_model"]
    code, _, err = run(user_line(user, *right))
    assert code == 0 and "look swapped" not in err


def test_tune_a_user_env_with_a_learned_model_file(user, tmp_path):
    import gymnasium as gym

    from residual_mppi_gym.dynamics import MLPDynamics

    env = gym.make("my_line_env:UserLine-v0")
    MLPDynamics(env.observation_space, env.action_space, hidden=(8,)).save(tmp_path / "learned" / "model.pt")
    storage = f"sqlite:///{tmp_path / 's.db'}"
    argv = user_line(user, "--addon", "my_line_env:push_right", "--dynamics", str(tmp_path / "learned"), "--storage", storage)
    code, out, err = run(argv)
    assert code == 0, err
    assert "best config:" in out
    other = MLPDynamics(gym.spaces.Box(-1, 1, (3,)), env.action_space, hidden=(8,))
    other.save(tmp_path / "other.pt")
    argv = user_line(user, "--addon", "my_line_env:push_right", "--dynamics", str(tmp_path / "other.pt"), "--storage", storage)
    code, _, err = run(argv)
    assert code == 2 and err.startswith(f"residual-mppi tune: error: --dynamics {tmp_path / 'other.pt'}: ") and "(3,)" in err


def refusals(user):
    """``(argv, what the one error line must say)``: each reaches a different check or library message."""
    zip_file = str(user / "line_sac.zip")
    pendulum = ["tune", "--env-id", "Pendulum-v1", "--prior", "pendulum_sac", "--no-progress"]
    analytic = "residual_mppi_gym.dynamics.analytic:PendulumDynamics"
    addon, model = ["--addon", "my_line_env:push_right"], ["--dynamics", "my_line_env:line_model"]
    swapped = ["--addon", "my_line_env:line_model", "--dynamics", "my_line_env:push_right"]
    learn = ["learn-dynamics", "--steps", "40", "--out", "OUT"]
    return [
        # imports and SB3's unpickling loader need --trusted
        (user_line(user, *addon, *model, trusted=False),
         "--env-id 'my_line_env:UserLine-v0': importing an env from the module 'my_line_env' runs its code; pass --trusted"),
        ([*pendulum, *addon, "--dynamics", analytic], "--addon 'my_line_env:push_right': importing a reward"),
        ([*pendulum, "--addon", "pendulum", *model], "--dynamics 'my_line_env:line_model': importing a dynamics class"),
        (["tune", "--env-id", "Pendulum-v1", "--prior", zip_file, "--addon", "pendulum", "--dynamics", analytic],
         f"refusing to load the prior '{zip_file}' without --trusted"),
        # the library's keywords said as flags
        ([*user_line(user, *addon, *model, prior=False), "--prior", zip_file],
         "which SB3 algorithm saved it is unknown; pass --algo ("),
        ([*user_line(user, *addon, *model, prior=False), "--prior", zip_file, "--algo", "PPO"],
         "line_sac.zip' was saved by SAC (its policy class is SAC's), not PPO: pass --algo SAC"),
        (user_line(user, *swapped), "--dynamics looks like a reward: it takes (obs, action, next_obs) (its signature: "
         "push_right(obs, action, next_obs)), but --dynamics must be a dynamics model"),
        (user_line(user, *swapped), "did you swap --addon and --dynamics?"),
        ([*pendulum, "--addon", "residual_mppi_gym.rewards.pendulum:torque_penalty", "--dynamics", analytic],
         "--addon failed when called as r(obs, action, next_obs)"),
        (["tune", "--env-id", "my_line_env:UserLine-v0", "--trusted", "--prior", "pendulum_sac", *addon, *model],
         "--prior was made for observations of shape (3,), but the env's observation space has shape (1,)"),
        (user_line(user, *addon), "--env-id: a user env needs --dynamics too"),
        (user_line(user, *addon, *model, "--objective", "total"),
         "--objective total scores the env's own reward: give it batched as --basic"),
        (user_line(user, *addon, *model, "--base", "MPPIConfig(objective='guided')"),
         "--base: objective='guided' scores the basic reward: give it as --basic"),
        ([*pendulum, "--addon", "pendulum", "--dynamics", "nosuch"], "--dynamics: 'nosuch' is neither a model file"),
        ([*pendulum, "--addon", "pendulum", "--dynamics", "halfcheetah_mlp"], "--dynamics halfcheetah_mlp: "),
        (["tune", "--task", "pendulum", "--env-kwargs", '{"g": 9.0}'], "--env-kwargs: only with --env-id"),
        (["tune", "--task", "pendulum", "--trusted", "--dynamics", "my_line_env:push_right"], "--dynamics looks like a reward"),
        ([*learn, "--env-id", "Pendulum-v1", "--prior", "pendulum_sac", "--simulator"],
         "--simulator ranks samples by the add-on's return: give --addon"),
        ([*learn, "--env-id", "my_line_env:UserLine-v0", "--prior", zip_file, "--trusted"], "pass --algo ("),
    ]  # fmt: skip


def test_every_refusal_is_one_line_in_command_line_words(user, tmp_path):
    for argv, says in refusals(user):
        argv = [str(tmp_path / "out") if a == "OUT" else a for a in argv]
        code, _, err = run(argv)
        assert code == 2, (argv, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1, (argv, err)
        assert says in lines[0], (argv, lines[0])
        assert not LIBRARY_WORDS.search(lines[0]), (argv, lines[0])


def test_a_stored_study_of_other_settings_names_them_by_their_flags(tmp_path):
    argv = ["tune", "--task", "pendulum", "--trials", "1", "--seeds", "0", "--no-progress", "--base-samples", "8",
            "--storage", f"sqlite:///{tmp_path / 's.db'}", "--study-name", "mine"]  # fmt: skip
    assert run([*argv, "--episode-steps", "3"])[0] == 0
    code, _, err = run([*argv, "--episode-steps", "4"])
    assert code == 2
    assert "other settings (--episode-steps: 3 there, 4 here): use the same settings to resume it, or another --study-name" in err
    assert not LIBRARY_WORDS.search(err)


def test_a_budget_nothing_meets_says_what_to_change_in_flags():
    argv = ["tune", "--task", "pendulum", "--trials", "1", "--episode-steps", "3", "--seeds", "0", "--no-progress",
            "--budget-ms", "1e-6", "--samples", "64", "--horizons", "5", "--storage", "sqlite:///:memory:"]  # fmt: skip
    code, _, err = run(argv)
    assert code == 2
    assert "Raise the budget (--budget-ms)" in err and "precision='bf16' in --base)" in err


def test_each_translated_phrase_is_one_the_package_says():
    """``CLI_WORDS`` stays live: each library phrase it translates is still in the package's source (not its own)."""
    source = "".join(p.read_text() for p in sorted(ROOT.rglob("*.py")) if p.name != "cli_args.py")
    flat = re.sub(r'"\s*\n\s*(f?)"', "", source)  # implicit string concatenation across lines, joined
    for library, command_line in CLI_WORDS:
        assert library in flat, library
        assert "=" not in command_line.replace("precision='bf16'", ""), command_line
        assert cli_words(f"x {library} y") == f"x {command_line} y"


def test_a_module_in_the_current_folder_imports_as_under_python_m(tmp_path, monkeypatch):
    """The console script does not put the cwd on sys.path (``python -m`` does): the CLI adds it, last, so the
    README's ``my_rewards.py`` beside the user imports by ``--addon my_rewards:NAME``."""
    (tmp_path / "my_cwd_rewards.py").write_text("def push(obs, action, next_obs):\n    return -action[:, 0] ** 2\n")
    monkeypatch.chdir(tmp_path)
    kept = [p for p in sys.path if p not in ("", ".", str(tmp_path))]
    monkeypatch.setattr(sys, "path", kept)  # as the console script starts: no cwd entry
    monkeypatch.delitem(sys.modules, "my_cwd_rewards", raising=False)
    argv = ["tune", "--env-id", "Pendulum-v1", "--prior", "pendulum_sac", "--addon", "my_cwd_rewards:push", "--trusted"]
    argv += ["--dynamics", "residual_mppi_gym.dynamics.analytic:PendulumDynamics", "--storage", "sqlite:///:memory:", *QUICK]
    code, out, err = run(argv)
    assert code == 0, err
    assert "best config:" in out and sys.path[-1] == str(tmp_path)  # appended: installed packages come first
    run(argv)
    assert sys.path.count(str(tmp_path)) == 1  # once


def test_warnings_in_flags_prints_the_packages_at_once_and_passes_others():
    import warnings

    from residual_mppi_gym.cli.common import warnings_in_flags
    from residual_mppi_gym.errors import ResidualMPPIWarning

    err = io.StringIO()
    with contextlib.redirect_stderr(err), warnings.catch_warnings(record=True) as others:
        warnings.simplefilter("always")
        with warnings_in_flags("residual-mppi x"):
            warnings.warn("pass trusted=True", ResidualMPPIWarning, stacklevel=1)
            assert err.getvalue() == "residual-mppi x: warning: pass --trusted\n"  # printed when raised
            warnings.warn("something else", UserWarning, stacklevel=1)
    assert [str(w.message) for w in others] == ["something else"]  # shown as Python shows it (here: recorded)
    assert err.getvalue().count("warning:") == 1
