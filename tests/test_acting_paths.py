"""Every place in the package that steps a Gymnasium env checks the action first (issue 37, docs/guarantees.md 1).

``tests/test_acting_wrappers.py`` drives each acting wrapper with NaN; this walk covers the class: any
function of ``residual_mppi_gym`` that calls ``<something env>.step(...)`` (``env``, ``self.env``,
``sim_env``, ...) must call ``require_finite_action`` too, so a new acting path without the check fails here.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "residual_mppi_gym"


def _receiver(call: ast.Call) -> str:
    func = call.func
    assert isinstance(func, ast.Attribute)
    return ast.unparse(func.value)


def env_steps_without_check() -> tuple[list[str], int]:
    """``(unchecked "path:line function" entries, number of env.step calls found)``."""
    unchecked, found = [], 0
    for path in sorted(ROOT.rglob("*.py")):
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            calls = [n for n in ast.walk(fn) if isinstance(n, ast.Call)]
            steps = [
                n
                for n in calls
                if isinstance(n.func, ast.Attribute) and n.func.attr == "step" and _receiver(n).lower().endswith("env")
            ]
            checked = any(
                (isinstance(n.func, ast.Name) and n.func.id == "require_finite_action")
                or (isinstance(n.func, ast.Attribute) and n.func.attr == "require_finite_action")
                for n in calls
            )
            found += len(steps)
            if steps and not checked:
                unchecked += [f"{path.relative_to(ROOT.parent)}:{n.lineno} {fn.name}" for n in steps]
    return unchecked, found


def test_every_env_step_in_the_package_checks_its_action():
    unchecked, found = env_steps_without_check()
    assert found >= 15, found  # the walk sees the package's acting paths
    assert unchecked == [], "env.step without require_finite_action:\n" + "\n".join(unchecked)
