"""Argument types and checks every command line shares: bounded numbers, seeds, folders, planning memory.

Each type function raises :class:`argparse.ArgumentTypeError`, so argparse prints its usage
line and ``argument --flag: expected X, got Y`` and exits with status 2 (never a traceback).

Example:
    >>> episodes = integer(1, 1000)
    >>> episodes("3")
    3
    >>> episodes("0")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: expected an integer in 1..1000, got '0'
    >>> real(0.0, low_open=True)("nan")
    Traceback (most recent call last):
    ...
    argparse.ArgumentTypeError: expected a finite number > 0, got 'nan'
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

#: The largest reset seed: NumPy's legacy ``np.random.seed`` (and so SB3's ``set_random_seed``)
#: accepts 0..2**32 − 1; Gymnasium's ``reset(seed=)`` and ``torch.manual_seed`` accept more.
MAX_SEED = 2**32 - 1
#: The most torch threads a command accepts: 4 × this machine's CPUs (at least 64).
MAX_THREADS = max(64, 4 * (os.cpu_count() or 1))
#: ``K`` at most, before any memory estimate: 2**24 sampled sequences per observation.
MAX_SAMPLES = 2**24
#: ``T`` at most: 10 000 planning steps.
MAX_HORIZON = 10_000
#: Episode length at most (each step's trace stays in memory and in the episode file).
MAX_EPISODE_STEPS = 1_000_000
#: Bytes per sample and step beyond the sequences themselves (network activations, states).
_PER_SAMPLE_FLOATS = 2048


def _fail(expected: str, text: str, why: str | None = None) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f"expected {expected}, got {text!r}" + (f" — {why}" if why else ""))


def integer(low: int | None = None, high: int | None = None, *, why: str | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in ``low..high`` (inclusive; ``None``: unbounded on that side).

    Args:
        low: The smallest accepted value.
        high: The largest accepted value.
        why: Why the bounds are what they are, appended to the error.
    """
    if low is not None and high is not None:
        expected = f"an integer in {low}..{high}"
    elif low is not None:
        expected = f"an integer >= {low}"
    elif high is not None:
        expected = f"an integer <= {high}"
    else:
        expected = "an integer"

    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except (TypeError, ValueError):
            raise _fail(expected, text, why) from None
        if (low is not None and value < low) or (high is not None and value > high):
            raise _fail(expected, text, why)
        return value

    parse.__name__ = "integer"
    return parse


def real(
    low: float = -math.inf,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = False,
    why: str | None = None,
) -> Callable[[str], float]:
    """An argparse type: a finite float in ``[low, high]`` (``low_open``/``high_open``: that end excluded)."""
    parts = []
    if low > -math.inf:
        parts.append(f"{'>' if low_open else '>='} {low:g}")
    if high < math.inf:
        parts.append(f"{'<' if high_open else '<='} {high:g}")
    expected = "a finite number" + (" " + " and ".join(parts) if parts else "")

    def parse(text: str) -> float:
        try:
            value = float(text.strip())
        except (TypeError, ValueError):
            raise _fail(expected, text, why) from None
        if not math.isfinite(value):
            raise _fail(expected, text, why)
        if value < low or (low_open and value == low) or value > high or (high_open and value == high):
            raise _fail(expected, text, why)
        return value

    parse.__name__ = "real"
    return parse


#: A reset seed (0..:data:`MAX_SEED`).
seed = integer(0, MAX_SEED, why="NumPy's and SB3's seeding accept 0..2**32-1")
#: Torch threads (1..:data:`MAX_THREADS`).
threads = integer(1, MAX_THREADS, why=f"more than 4 per CPU ({os.cpu_count()} here) only slows torch down")
#: ``K``.
samples = integer(1, MAX_SAMPLES)
#: ``T``.
horizon = integer(1, MAX_HORIZON)
#: An episode length limit.
episode_steps = integer(1, MAX_EPISODE_STEPS)
#: A positive finite float.
positive = real(0.0, low_open=True)
#: A finite float >= 0.
non_negative = real(0.0)


def integers(low: int, high: int, *, at_most: int = 64) -> Callable[[str], tuple[int, ...]]:
    """An argparse type: comma-separated integers, each in ``low..high``, at most ``at_most`` of them."""
    one = integer(low, high)

    def parse(text: str) -> tuple[int, ...]:
        parts = [p for p in text.split(",") if p.strip()]
        if not parts or len(parts) > at_most:
            raise _fail(f"1 to {at_most} comma-separated integers in {low}..{high}", text)
        try:
            return tuple(one(p) for p in parts)
        except argparse.ArgumentTypeError:
            raise _fail(f"comma-separated integers, each in {low}..{high}", text) from None

    parse.__name__ = "integers"
    return parse


def real_range(low: float = 0.0, *, low_open: bool = True) -> Callable[[str], tuple[float, float]]:
    """An argparse type: ``LOW,HIGH``, two finite floats above ``low`` with ``LOW <= HIGH``."""
    one = real(low, low_open=low_open)
    expected = f"LOW,HIGH: two finite numbers {'>' if low_open else '>='} {low:g} with LOW <= HIGH"

    def parse(text: str) -> tuple[float, float]:
        parts = text.split(",")
        if len(parts) != 2:
            raise _fail(expected, text)
        try:
            first, second = one(parts[0]), one(parts[1])
        except argparse.ArgumentTypeError:
            raise _fail(expected, text) from None
        if first > second:
            raise _fail(expected, text)
        return first, second

    parse.__name__ = "real_range"
    return parse


# -- folders -----------------------------------------------------------------------------------
def _first_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if os.path.lexists(candidate):
            return candidate
    return Path(".")


def output_dir(text: str) -> str:
    """An argparse type: a folder this process can create or write in (a new one, or an existing folder).

    Refuses an existing file, a path under a file, and a place without write permission.
    """
    if not text.strip():
        raise _fail("a folder path", text)
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise _fail("a folder (new or existing)", text, "it is a file: choose another path")
    base = _first_existing(path)
    if not base.is_dir():
        raise _fail("a folder (new or existing)", text, f"{str(base)!r} is a file, so nothing can be made under it")
    if not os.access(base, os.W_OK | os.X_OK):
        raise _fail("a folder this user can write", text, f"no write permission in {str(base)!r}")
    return text


def output_file(text: str) -> str:
    """An argparse type: a file path whose folder can be made or written in, not an existing folder."""
    if not text.strip():
        raise _fail("a file path", text)
    path = Path(text).expanduser()
    if path.is_dir():
        raise _fail("a file path", text, "it is a folder")
    output_dir(str(path.parent))
    return text


def existing_dir(text: str) -> str:
    """An argparse type: an existing folder."""
    path = Path(text).expanduser()
    if not path.exists():
        raise _fail("an existing folder", text, "no such path")
    if not path.is_dir():
        raise _fail("a folder", text, "it is a file")
    if not os.access(path, os.R_OK | os.X_OK):
        raise _fail("a folder this user can read", text, "permission denied")
    return text


# -- parsers built elsewhere (builders' config options) -----------------------------------------
def harden(parser: argparse.ArgumentParser, types: Mapping[str, Callable[[str], Any]]) -> None:
    """Give the options of ``parser`` bounded types: ``types`` by ``dest``, finite numbers for the rest.

    The builders' parsers (:func:`~residual_mppi_gym.utils.pipeline.add_config_arguments`)
    type a config's ``int`` and ``float`` fields as plain ``int``/``float``, which take ``1e309``,
    ``nan`` and ``2**70``; this swaps those types after the parser is built.

    Raises:
        KeyError: ``types`` names a ``dest`` the parser lacks.
    """
    actions = {action.dest: action for action in parser._actions}
    unknown = sorted(set(types) - set(actions))
    if unknown:
        raise KeyError(f"harden: the parser has no options {unknown}")
    for dest, kind in types.items():
        actions[dest].type = kind
    for action in parser._actions:
        if action.dest in types:
            continue
        if action.type is int:
            action.type = integer(-(2**63), 2**63 - 1)
        elif action.type is float:
            action.type = real()


# -- planning memory ----------------------------------------------------------------------------
def available_memory() -> int | None:
    """Bytes of memory available now (``MemAvailable`` of /proc/meminfo, else physical memory; ``None``: unknown)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def planning_memory(samples: int, horizon: int, obs_dim: int, action_dim: int, *, batch: int = 1, bytes_per: int = 4) -> int:
    """An estimate of the bytes one planning step takes (:meth:`~residual_mppi_gym.planner.core.ResidualMPPI.plan_batch`).

    The planner holds ``(T, B, K, m)`` noise, actions and their difference at once (three copies),
    ``B·K`` rows of observations and states for a few steps, and the networks' activations of
    ``B·K`` rows (a 4×256 MLP dynamics and the prior: about :data:`_PER_SAMPLE_FLOATS` floats a row).

    Example:
        >>> planning_memory(1000, 5, 17, 6) // 1024  # HalfCheetah at K = 1000: about 8.7 MiB
        8882
    """
    per_row = 3 * horizon * action_dim + 8 * obs_dim + _PER_SAMPLE_FLOATS
    return int(batch) * int(samples) * per_row * bytes_per


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} PiB"  # pragma: no cover


def check_planning_memory(
    samples: int, horizon: int, obs_dim: int, action_dim: int, *, flags: str = "--samples/--horizon", share: float = 0.5
) -> None:
    """Refuse a ``K``, ``T`` whose planning would take more than ``share`` of the memory available.

    Raises:
        ValueError: naming ``flags``, the estimate and what is available.
    """
    need = planning_memory(samples, horizon, obs_dim, action_dim)
    have = available_memory()
    if have is not None and need > share * have:
        raise ValueError(
            f"{flags}: expected a K and T that fit in memory, got K={samples}, T={horizon}: planning needs about "
            f"{_size(need)} (K·(3·T·{action_dim} actions + 8·{obs_dim} obs + {_PER_SAMPLE_FLOATS} activations) "
            f"floats), over {share:.0%} of the {_size(have)} available — lower K or T"
        )


#: Library words a command can reach, and what its command line calls them (:func:`cli_words`): each phrase is the
#: library's, and every command that can reach it has the flag (``--trusted``; ``--algo`` where a ``--prior`` path
#: loads, learn-dynamics and tune; ``--simulator`` and ``--addon``, learn-dynamics; the search space's, the study's
#: and the budget's, tune; the rewards' roles, tune's warnings). tests/test_cli_errors.py and tests/test_cli_tune.py run
#: command lines that reach them.
CLI_WORDS = (
    ("trusted=True (--trusted on the command line)", "--trusted"),
    ("trusted=True (--trusted)", "--trusted"),
    ("trusted=True", "--trusted"),
    ("which SB3 algorithm saved it is unknown; pass algo= (", "which SB3 algorithm saved it is unknown; pass --algo ("),
    ("simulator=True ranks samples", "--simulator ranks samples"),
    ("give addon= (the add-on reward r_R)", "give --addon (the add-on reward r_R)"),
    # tune
    ("give SearchSpace(noise_std=(low, high))", "give --noise-std-range LOW,HIGH"),
    ("another study_name (--study-name)", "another --study-name"),
    ("(more torch threads --threads, precision='bf16')", "(more torch threads --threads, precision='bf16' in --base)"),
    # the rewards' roles (rewards.roles): tune's warnings
    ("addon_reward and basic_reward look swapped", "--addon and --basic look swapped"),
    ("basic_reward is the env's own reward", "--basic is the env's own reward"),
    ("the env's reward is basic_reward's", "the env's reward is --basic's"),
    ("basic_reward runs against the env's own reward", "--basic runs against the env's own reward"),
)


def cli_words(message: str) -> str:
    """A library message in command-line words: ``trusted=True`` is the ``--trusted`` flag there (:data:`CLI_WORDS`).

    Example:
        >>> cli_words("refusing to load x without trusted=True: pass trusted=True (--trusted on the command line) only ...")
        'refusing to load x without --trusted: pass --trusted only ...'
    """
    for library, command_line in CLI_WORDS:
        message = message.replace(library, command_line)
    return ALGO_KEYWORD.sub(r"--algo \1", message)  # "pass algo='SAC'" is "pass --algo SAC" there


#: A library message's ``algo='NAME'`` (an SB3 algorithm to pass), said as the flag by :func:`cli_words`.
ALGO_KEYWORD = re.compile(r"\balgo='([A-Z0-9]+)'")


#: Set to ``1`` to let a command's exception propagate with its traceback (for developers).
DEBUG_ENV = "RESIDUAL_MPPI_DEBUG"


def user_errors() -> tuple[type[BaseException], ...]:
    """The exceptions bad input raises inside a command: printed as one error line, status 2."""
    import gymnasium as gym

    from residual_mppi_gym.errors import ResidualMPPIError

    return (ResidualMPPIError, ValueError, TypeError, KeyError, OSError, OverflowError, MemoryError, gym.error.Error)


def report_error(prog: str, exc: BaseException) -> int:
    """Print ``"<prog>: error: <message>"`` (one line, in command-line words) to stderr; returns 2.

    Raises:
        BaseException: ``exc`` itself when ``RESIDUAL_MPPI_DEBUG=1`` (the traceback, for developers).
    """
    import os
    import sys

    message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
    message = str(message) or type(exc).__name__
    if os.environ.get(DEBUG_ENV) == "1":
        raise exc
    print(f"{prog}: error: {cli_words(message)}", file=sys.stderr)
    return 2


def run_module(main: Callable[[], Any], prog: str) -> None:
    """A module's ``if __name__ == "__main__":`` body: ``main()``, bad input as one line and status 2.

    Exits with ``main``'s return value (0 for ``None``), 2 after a :func:`user_errors` exception.
    """
    import sys

    try:
        code = main()
    except user_errors() as exc:
        sys.exit(report_error(prog, exc))
    sys.exit(code or 0)


def registered_env_spec(env_id: str) -> Any:
    """The ``EnvSpec`` of a command line's env id, ``"module:EnvId"`` as ``gym.make`` reads it (the module imported first).

    Raises:
        ImportError: the ``module:`` part cannot be imported.
        gymnasium.error.Error: the id is not registered.
    """
    import importlib

    import gymnasium as gym

    module, sep, name = env_id.rpartition(":")
    if sep:  # the module registers the id; on the user's own command line importing it is theirs to ask
        importlib.import_module(module)
    return gym.spec(name)
