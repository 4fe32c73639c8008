"""pyproject.toml: one place for the version, extras that reference each other instead of repeating."""

import re
from pathlib import Path

import pytest

import residual_mppi_gym
from residual_mppi_gym._version import __version__

tomllib = pytest.importorskip("tomllib")  # Python 3.11+ (the package supports 3.10)
PYPROJECT = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]


def _name(requirement: str) -> str:
    return re.split(r"[\s\[<>=!~;]", requirement, maxsplit=1)[0].lower().replace("_", "-")


def test_the_version_is_written_once_in_version_py():
    assert "version" not in PROJECT and "version" in PROJECT["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "residual_mppi_gym._version.__version__"}
    assert residual_mppi_gym.__version__ == __version__


def test_no_requirement_is_listed_in_two_extras():
    seen: dict[str, str] = {}
    for extra, requirements in PROJECT["optional-dependencies"].items():
        for requirement in requirements:
            name = _name(requirement)
            if name == PROJECT["name"]:
                referenced = re.search(r"\[(.*)\]", requirement)
                assert referenced and set(referenced.group(1).split(",")) <= set(PROJECT["optional-dependencies"])
                continue
            assert name not in seen, f"{name} is in both [{seen[name]}] and [{extra}]: reference the extra instead"
            seen[name] = extra


def test_rich_stays_a_dependency_for_sb3s_progress_bar():
    # Nothing here imports rich, but pipelines/train_prior.py's `learn(progress_bar=True)` imports tqdm.rich.
    assert "rich" in {_name(r) for r in PROJECT["dependencies"]}
