"""The package's layers (docs/architecture.md): no import circle, and no module imports a layer above its own.

Every module of ``residual_mppi_gym`` is parsed with ``ast`` (nothing is imported) and each import is an edge:

* **runtime**: an ``import`` or ``from ... import`` anywhere (module level, inside functions and ``try``) and
  ``importlib.import_module("<literal>")``. Importing ``a.b.c`` from outside the package ``a.b`` also runs
  ``a/b/__init__.py``, so that is an edge too (not for the root package, which always runs first);
* **providers**: a module that imports ``PROVIDERS`` (:mod:`residual_mppi_gym.utils.registry`, the modules an
  untrusted file may make the package import) and calls ``importlib.import_module`` on a name imports every
  module ``PROVIDERS`` lists (a runtime edge: it imports them inside its functions);
* **type-only**: inside ``if TYPE_CHECKING:``;
* **lazy**: inside a module-level ``__getattr__`` (a re-export resolved on first access, after the module
  is initialised), the module names a lazily re-exporting ``__init__`` keeps in strings for importlib, and
  ``"module:attr"`` strings (Gymnasium entry points and env ids, imported by ``gym.make``);
* **deprecated**: ``__getattr__ = moved(__name__, ...)`` (:mod:`residual_mppi_gym.utils.deprecation`), an old
  path forwarding to where its names went.

Runtime edges form no cycle. Runtime, type-only and lazy edges never point to a higher layer. Deprecated
forwards only keep old paths working: they are exempt from both rules, but their targets must exist and no
module of the package may import a deprecated path.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "residual_mppi_gym"
PACKAGE = "residual_mppi_gym"

#: The layers, lowest first: a module may import its own layer and those before it.
LAYERS = ("base", "core", "assets", "tasks", "pipelines", "eval", "cli")

#: Module (and, for a package, everything in it) -> layer; the longest match wins, every module must match.
LAYER_OF = {
    # base: what every layer may use
    "residual_mppi_gym._version": "base",
    "residual_mppi_gym.errors": "base",
    "residual_mppi_gym.types": "base",
    "residual_mppi_gym.utils": "base",
    # core: the method and its parts, no task in sight
    "residual_mppi_gym": "core",  # the root package only: the public re-exports of core
    "residual_mppi_gym.nn": "core",
    "residual_mppi_gym.planner": "core",
    "residual_mppi_gym.priors": "core",
    "residual_mppi_gym.dynamics": "core",
    "residual_mppi_gym.rewards": "core",
    "residual_mppi_gym.spaces": "core",
    "residual_mppi_gym.wrappers": "core",
    "residual_mppi_gym.policy": "core",
    "residual_mppi_gym.bundle": "core",
    "residual_mppi_gym.policy_files": "core",  # ResidualMPPIPolicy's save/load file
    "residual_mppi_gym.components": "core",  # is each argument the kind its name says (wrapper, policy, tuner)
    "residual_mppi_gym.trust": "core",  # what a file may name without trusted=True (rewards, models, env ids)
    "residual_mppi_gym.envs": "core",
    "residual_mppi_gym.racing": "core",  # the racing case's env, map, model, rewards, split-state model
    # assets: the shipped files and their loaders by name
    "residual_mppi_gym.assets": "assets",
    # tasks: problem presets
    "residual_mppi_gym.tasks": "tasks",
    # pipelines: what builds shipped files (data -> model, env -> prior) and studies that build on it
    "residual_mppi_gym.pipelines": "pipelines",
    # eval: the harness, reports, figures, each task's report hooks
    "residual_mppi_gym.eval": "eval",
    "residual_mppi_gym.tuning": "eval",  # tune_config scores configs by episodes (eval.episodes.run_episode)
    # cli: the command line
    "residual_mppi_gym.cli": "cli",
}

RUNTIME, TYPE_ONLY, LAZY, DEPRECATED = "runtime", "type-only", "lazy", "deprecated"
_MODULE_STRING = re.compile(r"^[A-Za-z_][\w.]*(:[\w.\-]+)?$")


@dataclass(frozen=True)
class Edge:
    """``source`` imports ``target`` (module names) at ``path:line``, of a ``kind``; ``names``: what, for ``from``."""

    source: str
    target: str
    path: str
    line: int
    kind: str
    names: tuple[str, ...] = ()

    def where(self) -> str:
        return f"{self.path}:{self.line}"


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Module name -> file, for every ``.py`` under ``root`` (a package ``__init__`` is the package's name)."""
    found = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join(parts)] = path
    return found


def layer_of(module: str) -> str:
    """The layer of ``module`` (:data:`LAYER_OF`'s longest match; the root's entry is for the root alone)."""
    best = None
    for prefix in LAYER_OF:
        exact_root = prefix == PACKAGE
        if module == prefix or (not exact_root and module.startswith(prefix + ".")):
            if best is None or len(prefix) > len(best):
                best = prefix
    if best is None:
        raise KeyError(f"{module} has no layer: add it (or its package) to LAYER_OF in tests/test_layers.py")
    return LAYER_OF[best]


def _containing(name: str, known: dict[str, Path]) -> str | None:
    """``name`` or its nearest enclosing module that exists (``a.b.C`` -> ``a.b``), if in the package."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _literal_strings(node: ast.AST) -> list[str]:
    return [n.value for n in ast.walk(node) if isinstance(n, ast.Constant) and isinstance(n.value, str)]


class _Imports(ast.NodeVisitor):
    """Collects the edges of one module."""

    def __init__(self, module: str, path: Path, root: Path, known: dict[str, Path]) -> None:
        self.module, self.path, self.known = module, str(path.relative_to(root.parent)), known
        self.is_package = path.name == "__init__.py"
        self.edges: list[Edge] = []
        self.forwards: list[tuple[str, frozenset[str] | None, int]] = []  # (target, names or None: all, line)
        self.kind = [RUNTIME]
        self.dynamic_importlib = False

    def _add(self, target: str | None, line: int, names: tuple[str, ...] = ()) -> None:
        if target is not None and target != self.module:
            self.edges.append(Edge(self.module, target, self.path, line, self.kind[-1], names))

    def _absolute(self, node: ast.ImportFrom) -> str:
        if not node.level:
            return node.module or ""
        base = self.module if self.is_package else self.module.rpartition(".")[0]
        for _ in range(node.level - 1):
            base = base.rpartition(".")[0]
        return f"{base}.{node.module}" if node.module else base

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(_containing(alias.name, self.known), node.lineno)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = self._absolute(node)
        if not (base == PACKAGE or base.startswith(PACKAGE + ".")):
            return
        for alias in node.names:
            sub = f"{base}.{alias.name}"
            if sub in self.known:
                self._add(sub, node.lineno)
            else:
                self._add(_containing(base, self.known), node.lineno, (alias.name,))

    def visit_If(self, node: ast.If) -> None:
        if _is_type_checking(node.test):
            self.kind.append(TYPE_ONLY)
            for child in node.body:
                self.visit(child)
            self.kind.pop()
            for child in node.orelse:
                self.visit(child)
        else:
            self.generic_visit(node)

    def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
        lazy = node.name == "__getattr__" and node in self.top_level
        self.kind.append(LAZY if lazy else self.kind[-1])
        self.generic_visit(node)
        self.kind.pop()

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_Call(self, node: ast.Call) -> None:
        func = node.func
        name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
        if name == "import_module" and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                self._add(_containing(arg.value, self.known), node.lineno)
            else:
                self.dynamic_importlib = True
        elif name == "moved" and len(node.args) >= 2:
            targets = node.args[1]
            given = node.args[2] if len(node.args) > 2 else next((k.value for k in node.keywords if k.arg == "names"), None)
            if isinstance(targets, ast.Constant):
                self.forwards.append((targets.value, _names(given), node.lineno))
            elif isinstance(targets, ast.Dict):
                for key, value in zip(targets.keys, targets.values):
                    self.forwards.append((key.value, _names(value), node.lineno))  # type: ignore[union-attr]
            return  # its strings are forwards, not lazy imports
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:
        text = node.value
        if isinstance(text, str) and ":" in text and _MODULE_STRING.match(text):
            target = text.partition(":")[0]
            if target in self.known:
                self.kind.append(LAZY)
                self._add(target, node.lineno)
                self.kind.pop()

    def run(self, tree: ast.Module) -> None:
        self.top_level = set(tree.body)
        self.visit(tree)
        if self.dynamic_importlib:  # a lazily re-exporting module: module names in its strings are lazy edges
            self.kind.append(LAZY)
            for node in ast.walk(tree):
                if isinstance(node, ast.Constant) and isinstance(node.value, str):
                    for name in (node.value, f"{self.module}.{node.value}" if self.is_package else None):
                        if name in self.known and name != self.module:
                            self._add(name, node.lineno)
            self.kind.pop()


def _names(node: ast.expr | None) -> frozenset[str] | None:
    if node is None or (isinstance(node, ast.Constant) and node.value is None):
        return None
    return frozenset(_literal_strings(node))


@dataclass
class Graph:
    """The package's import edges and deprecated forwards."""

    known: dict[str, Path]
    edges: list[Edge]
    forwards: dict[str, list[tuple[str, frozenset[str] | None, int]]]

    @property
    def deprecated_modules(self) -> set[str]:
        """Modules that only forward every name elsewhere (an old path)."""
        return {m for m, fw in self.forwards.items() if any(names is None for _, names, _ in fw)}


REGISTRY_MODULE = f"{PACKAGE}.utils.registry"


def providers(known: dict[str, Path]) -> list[str]:
    """The modules ``PROVIDERS`` (:mod:`residual_mppi_gym.utils.registry`) lists, read from its dict literal."""
    path = known.get(REGISTRY_MODULE)
    if path is None:
        return []
    for node in ast.parse(path.read_text()).body:
        target = node.target if isinstance(node, ast.AnnAssign) else node.targets[0] if isinstance(node, ast.Assign) else None
        if isinstance(target, ast.Name) and target.id == "PROVIDERS" and node.value is not None:
            return sorted({name for name in _literal_strings(node.value) if name in known})
    return []


def build_graph(root: Path = ROOT) -> Graph:
    """Parse every module under ``root`` into a :class:`Graph`, with the implicit package-``__init__`` edges.

    A module that imports ``PROVIDERS`` and calls ``importlib.import_module`` on a name it does not spell out
    imports what ``PROVIDERS`` lists: an edge to each (:func:`providers`).
    """
    known = modules(root)
    listed = providers(known)
    edges: list[Edge] = []
    forwards = {}
    for module, path in known.items():
        visitor = _Imports(module, path, root, known)
        visitor.run(ast.parse(path.read_text(), str(path)))
        edges += visitor.edges
        reads_providers = any(e.target == REGISTRY_MODULE and "PROVIDERS" in e.names for e in visitor.edges)
        if reads_providers and visitor.dynamic_importlib:
            line = next(e.line for e in visitor.edges if e.target == REGISTRY_MODULE and "PROVIDERS" in e.names)
            edges += [Edge(module, target, visitor.path, line, RUNTIME) for target in listed if target != module]
        if visitor.forwards:
            forwards[module] = visitor.forwards
    implicit = []
    for edge in edges:
        package = edge.target.rpartition(".")[0]
        while package and package != PACKAGE:
            if not (edge.source == package or edge.source.startswith(package + ".")):
                implicit.append(Edge(edge.source, package, edge.path, edge.line, edge.kind, ()))
            package = package.rpartition(".")[0]
    return Graph(known, edges + implicit, forwards)


def _runtime(graph: Graph) -> dict[str, dict[str, Edge]]:
    runtime: dict[str, dict[str, Edge]] = {m: {} for m in graph.known}
    for edge in graph.edges:
        if edge.kind == RUNTIME:
            runtime[edge.source].setdefault(edge.target, edge)
    return runtime


def components(graph: Graph) -> list[list[str]]:
    """The strongly connected components of the runtime edges with more than one module (Tarjan)."""
    runtime = _runtime(graph)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in runtime[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for module in sorted(runtime):
        if module not in index:
            connect(module)
    return found


def cycles(graph: Graph) -> list[list[Edge]]:
    """One shortest cycle of runtime edges through the first module of each of :func:`components`."""
    runtime = _runtime(graph)
    found = []
    for component in components(graph):
        members, start = set(component), component[0]
        paths: dict[str, list[Edge]] = {start: []}
        queue = [start]
        while queue:  # breadth first, back to start within the component
            v = queue.pop(0)
            back = runtime[v].get(start)
            if back is not None:
                found.append([*paths[v], back])
                break
            for w, edge in sorted(runtime[v].items()):
                if w in members and w not in paths:
                    paths[w] = [*paths[v], edge]
                    queue.append(w)
    return found


def upward(graph: Graph) -> list[Edge]:
    """Edges (but deprecated forwards) from a module to one of a higher layer."""
    rank = {layer: i for i, layer in enumerate(LAYERS)}
    return [e for e in graph.edges if rank[layer_of(e.target)] > rank[layer_of(e.source)]]


@pytest.fixture(scope="module")
def graph() -> Graph:
    return build_graph()


def test_every_module_has_a_layer(graph):
    unknown = []
    for module in graph.known:
        try:
            layer_of(module)
        except KeyError as exc:
            unknown.append(str(exc))
    assert not unknown, "\n".join(unknown)


def test_no_import_circle(graph):
    found = cycles(graph)
    lines = []
    for cycle in found:
        lines.append(" -> ".join([cycle[0].source, *(e.target for e in cycle)]))
        lines += [f"    {e.where()}: {e.source} imports {e.target} ({e.kind})" for e in cycle]
    assert not found, f"{len(found)} import circle(s), imports inside functions included:\n" + "\n".join(lines)


def test_no_layer_imports_a_higher_one(graph):
    wrong = upward(graph)
    lines = [
        f"{e.where()}: {layer_of(e.source)} imports {layer_of(e.target)} ({e.source} -> {e.target}, {e.kind})" for e in wrong
    ]
    assert not wrong, "lower layers import higher ones (order: " + " < ".join(LAYERS) + "):\n" + "\n".join(lines)


def test_deprecated_paths_forward_to_modules_that_exist_and_nothing_imports_them(graph):
    problems = []
    for module, forwards in graph.forwards.items():
        for target, names, line in forwards:
            if target not in graph.known:
                problems.append(f"{graph.known[module].name}:{line}: {module} forwards to {target}, which does not exist")
                continue
            tree = ast.parse(graph.known[target].read_text())
            defined = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
            defined |= {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
            defined |= {
                (a.asname or a.name).split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names
            }
            missing = sorted((names or frozenset()) - defined)
            if missing:
                problems.append(f"{module} forwards {missing} to {target}, which does not define them")
    old = {(m, name) for m, fw in graph.forwards.items() for _, names, _ in fw for name in names or ()}
    for edge in graph.edges:
        if edge.target in graph.deprecated_modules:
            problems.append(f"{edge.where()}: {edge.source} imports the deprecated path {edge.target}")
        problems += [
            f"{edge.where()}: {edge.source} imports {edge.target}.{name}, which moved"
            for name in edge.names
            if (edge.target, name) in old
        ]
    assert not problems, "\n".join(problems)


def test_the_rules_catch_what_they_should(tmp_path):
    """A toy package: a function-level circle, an import through a package ``__init__``, an upward import."""
    pkg = tmp_path / PACKAGE
    for folder in ("", "tasks", "eval", "planner"):
        (pkg / folder).mkdir(parents=True, exist_ok=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "tasks" / "__init__.py").write_text("from residual_mppi_gym.tasks.task import TASK\n")
    (pkg / "tasks" / "task.py").write_text("def figures():\n    from residual_mppi_gym.eval import report\n")
    (pkg / "eval" / "report.py").write_text("from residual_mppi_gym.tasks import TASK\n")
    (pkg / "planner" / "core.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from residual_mppi_gym.eval import report\n"
    )
    toy = build_graph(pkg)
    found = {frozenset(e.source for e in cycle) for cycle in cycles(toy)}
    assert frozenset({"residual_mppi_gym.tasks", "residual_mppi_gym.tasks.task", "residual_mppi_gym.eval.report"}) in found
    assert {(e.source, e.kind) for e in upward(toy)} == {
        ("residual_mppi_gym.tasks.task", RUNTIME),
        ("residual_mppi_gym.planner.core", TYPE_ONLY),
    }


def test_the_modules_providers_lists_are_imports_of_who_imports_them(tmp_path):
    """A toy package: ``PROVIDERS`` names a case module in a string; the module that imports them by name climbs."""
    pkg = tmp_path / PACKAGE
    for folder in ("", "utils", "dynamics", "racing"):
        (pkg / folder).mkdir(parents=True, exist_ok=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "utils" / "registry.py").write_text('PROVIDERS: dict = {"model": ("residual_mppi_gym.racing.split",)}\n')
    (pkg / "racing" / "split.py").write_text("from residual_mppi_gym.utils.registry import PROVIDERS\n")
    (pkg / "dynamics" / "files.py").write_text(
        "import importlib\nfrom residual_mppi_gym.utils.registry import PROVIDERS\n"
        "def load():\n    for module in PROVIDERS['model']:\n        importlib.import_module(module)\n"
    )
    toy = build_graph(pkg)
    assert providers(toy.known) == ["residual_mppi_gym.racing.split"]
    assert [(e.source, e.target, e.kind) for e in toy.edges if e.target == "residual_mppi_gym.racing.split"] == [
        ("residual_mppi_gym.dynamics.files", "residual_mppi_gym.racing.split", RUNTIME)
    ]
    assert [(folder_of(e.source), folder_of(e.target)) for e in folders_upward(toy)] == [("dynamics", "racing")] * 2


def test_no_forward_is_left_and_old_paths_are_gone(graph):
    """The package is pre-1.0: a moved name is a CHANGELOG.md line, not a forwarding shim (issue 38)."""
    import importlib

    assert graph.forwards == {}, f"modules that forward names elsewhere: {sorted(graph.forwards)}"
    sources = {m: p.read_text() for m, p in graph.known.items()}
    assert not [m for m, text in sources.items() if "DeprecationWarning" in text and "moved to" in text]
    old = {
        "residual_mppi_gym.envs.racetrack": None,
        "residual_mppi_gym.dynamics.split": None,
        "residual_mppi_gym.dynamics.build_split": None,
        "residual_mppi_gym.rewards.highway": None,
        "residual_mppi_gym.eval.racing": None,
        "residual_mppi_gym.racing.report": None,
        "residual_mppi_gym.racing.build_split": None,
        "residual_mppi_gym.eval.plots": None,
        "residual_mppi_gym.utils.deprecation": None,
        "residual_mppi_gym.utils.imports": None,
        "residual_mppi_gym.tasks.racetrack": "lap_metrics",
        "residual_mppi_gym.tasks": "Trace",
        "residual_mppi_gym.tasks.pointmaze": "maze_episode_metrics",
        "residual_mppi_gym.priors.base": "as_prior",
        "residual_mppi_gym.priors": "behaviour_cloning",
        "residual_mppi_gym.dynamics": "build_dynamics",
        "residual_mppi_gym.planner.core": "ResidualMPPI",
        "residual_mppi_gym.dynamics.files": None,
    }
    for module, name in old.items():
        if name is None:
            with pytest.raises(ModuleNotFoundError):
                importlib.import_module(module)
        else:
            assert not hasattr(importlib.import_module(module), name), f"{module}.{name} still resolves"
    changelog = (ROOT.parent / "CHANGELOG.md").read_text()
    missing = [m for m in old if m not in changelog and f"{m}.{old[m]}" not in changelog]
    assert not missing, f"CHANGELOG.md does not say where these went: {missing}"


def test_importing_the_planner_loads_no_gymnasium_sb3_or_wrapper():
    """``import residual_mppi_gym.planner`` (and ``.core``) costs only the pure-tensor planner (issue 38)."""
    import subprocess
    import sys

    code = (
        "import sys, json\n"
        "import residual_mppi_gym.planner, residual_mppi_gym.planner.core\n"
        "from residual_mppi_gym.planner import MPPIConfig, ResidualMPPICore\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    import json

    loaded = set(json.loads(out))
    heavy = {"gymnasium", "stable_baselines3", "mujoco", "highway_env", "gymnasium_robotics"}
    assert not heavy & loaded, sorted(heavy & loaded)
    assert not [m for m in loaded if m.startswith("residual_mppi_gym.wrappers")]
    assert len([m for m in loaded if m.startswith("residual_mppi_gym")]) <= 25
    # and the root still gives every public name, on first use
    code = "import residual_mppi_gym as r; print(r.ResidualMPPIWrapper.__module__, r.MPPIConfig.__module__, sorted(dir(r))[:2])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "residual_mppi_gym.wrappers.residual_mppi residual_mppi_gym.planner.config" in out


#: The Gymnasium-facing folders of the core layer (docs/architecture.md): the wrappers, the SB3 policy, its file, the bundle.
GYMNASIUM_FOLDERS = ("wrappers", "policy", "policy_files", "bundle")


def test_every_core_module_is_type_checked_strictly(graph):
    """mypy's strict flags cover every module of the base and core layers, the Gymnasium-facing ones included
    (pyproject.toml; issue 38 item 7)."""
    import fnmatch

    tomllib = pytest.importorskip("tomllib")  # Python 3.11+ (the package supports 3.10)
    config = tomllib.loads((ROOT.parent / "pyproject.toml").read_text())["tool"]["mypy"]
    strict = next(o["module"] for o in config["overrides"] if o.get("disallow_untyped_defs"))
    ignored = [m for o in config["overrides"] if o.get("ignore_errors") for m in o["module"]]
    loose = [
        m
        for m in graph.known
        if layer_of(m) in ("base", "core")
        and not any(fnmatch.fnmatch(m, pattern) or m == pattern.removesuffix(".*") for pattern in strict)
    ]
    assert not loose, f"core modules mypy checks in basic mode only: {sorted(loose)}"
    assert not [m for m in ignored if layer_of(m) in ("base", "core")]
    gymnasium_layer = [m for m in graph.known if folder_of(m) in GYMNASIUM_FOLDERS]
    assert {folder_of(m) for m in gymnasium_layer} == set(GYMNASIUM_FOLDERS)
    assert all(layer_of(m) == "core" for m in gymnasium_layer)  # so the check above covers them


def folder_of(module: str) -> str:
    """The top-level folder (or root module) of ``module`` under the package: ``residual_mppi_gym.eval.jobs`` -> ``eval``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def folder_pairs(graph: Graph) -> set[frozenset[str]]:
    """Pairs of top-level folders that import each other, counting every kind of import."""
    edges = {(folder_of(e.source), folder_of(e.target)) for e in graph.edges}
    return {frozenset((a, b)) for a, b in edges if a and b and a != b and (b, a) in edges}


#: The folders (and top-level modules) of the package, lowest first (docs/architecture.md, "Folders"): a folder imports
#: only those before it, with every kind of import counted. A new folder has to be given its place here.
FOLDER_ORDER = (
    # base
    "_version",
    "errors",
    "types",
    "utils",
    # core: the method's parts, the racing case's problem code and env registration, the Gymnasium-facing layer
    "nn",
    "rewards",
    "spaces",
    "priors",
    "dynamics",
    "planner",
    "racing",
    "envs",
    "trust",
    "components",
    "policy_files",
    "policy",
    "wrappers",
    "bundle",
    # then one folder a layer
    "assets",
    "tasks",
    "pipelines",
    "eval",
    "tuning",
    "cli",
)


def folders_upward(graph: Graph) -> list[Edge]:
    """Edges from a folder to one at or after it in :data:`FOLDER_ORDER` (but within a folder)."""
    rank = {folder: i for i, folder in enumerate(FOLDER_ORDER)}
    return [
        e
        for e in graph.edges
        if folder_of(e.source) and folder_of(e.target) and folder_of(e.source) != folder_of(e.target)
        and rank[folder_of(e.target)] > rank[folder_of(e.source)]
    ]  # fmt: skip


def test_every_folder_has_a_place(graph):
    folders = {folder_of(m) for m in graph.known} - {""}
    assert not folders - set(FOLDER_ORDER), f"add these folders to FOLDER_ORDER: {sorted(folders - set(FOLDER_ORDER))}"
    assert len(set(FOLDER_ORDER)) == len(FOLDER_ORDER)


def test_no_two_folders_import_each_other(graph):
    """0 folder pairs (issue 38 item 2; 9 before pipelines/, then 3, all the racing case's)."""
    pairs = folder_pairs(graph)
    assert not pairs, f"folders importing each other: {sorted(sorted(p) for p in pairs)}"


def test_no_folder_imports_one_above_it(graph):
    """0 arrows back up between folders, so no folder circle of any length: module-level, function-level,
    ``TYPE_CHECKING`` and lazy imports alike (issue 38 item 2)."""
    wrong = folders_upward(graph)
    lines = [f"{e.where()}: {folder_of(e.source)} imports {folder_of(e.target)} ({e.target}, {e.kind})" for e in wrong]
    assert not wrong, "folders import folders above them (order: " + " < ".join(FOLDER_ORDER) + "):\n" + "\n".join(lines)


def test_the_folder_rule_catches_a_circle(tmp_path):
    """A toy package: two folders importing each other through a function-level and a lazy import."""
    pkg = tmp_path / PACKAGE
    for folder in ("", "dynamics", "racing"):
        (pkg / folder).mkdir(parents=True, exist_ok=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "dynamics" / "files.py").write_text("def load():\n    from residual_mppi_gym.racing import split\n")
    (pkg / "racing" / "split.py").write_text("from residual_mppi_gym.dynamics import files\n")
    toy = build_graph(pkg)
    assert folder_pairs(toy) == {frozenset(("dynamics", "racing"))}
    assert [(folder_of(e.source), folder_of(e.target)) for e in folders_upward(toy)] == [("dynamics", "racing")] * 2
