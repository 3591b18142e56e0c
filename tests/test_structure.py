"""The import structure of the packages: no cycle between modules, and the layering that
DESIGN.md fixes (``localization`` runs on a robot: it imports neither ``mujoco`` nor ``sim``).

Every module of ``sim`` and ``localization`` is found by walking the packages (nothing is
listed here) and read with ``ast``, never imported. Imports inside functions count like
module-level ones: a lazy import still ties the two modules (it only defers the failure), so
a cycle through one is a cycle. ``if TYPE_CHECKING:`` blocks are left out (they never run).
"""
from __future__ import annotations

import ast
import importlib.util
import pkgutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "localization")


def _modules() -> dict[str, Path]:
    """``{dotted name: source path}`` of every module of :data:`PACKAGES` (packages as their
    ``__init__``)."""
    out = {}
    for pkg in PACKAGES:
        init = ROOT / pkg / "__init__.py"
        out[pkg] = init
        for info in pkgutil.walk_packages([str(ROOT / pkg)], prefix=f"{pkg}."):
            base = ROOT.joinpath(*info.name.split("."))
            path = base / "__init__.py" if info.ispkg else base.with_suffix(".py")
            out[info.name] = path
    return out


MODULES = _modules()


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imported(name: str, path: Path) -> set[str]:
    """The absolute names ``name``'s source imports (module level, in functions, in
    classes; relative imports resolved), each the module itself or ``module.attribute``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()

    def visit(node):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child):
                for sub in child.orelse:
                    visit(sub)
                continue
            if isinstance(child, ast.Import):
                out.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = importlib.util.resolve_name("." * child.level + (child.module or ""),
                                                       package)
                else:
                    base = child.module
                out.add(base)
                out.update(f"{base}.{a.name}" for a in child.names if a.name != "*")
            visit(child)
    visit(tree)
    return out


def _graph() -> dict[str, set[str]]:
    """``{module: the modules of the packages it imports}`` (an imported name that is a
    module counts as that module, else as the module it comes from)."""
    graph = {}
    for name, path in MODULES.items():
        deps = set()
        for target in _imported(name, path):
            while target and target not in MODULES:
                target = target.rpartition(".")[0]
            if target and target != name:
                deps.add(target)
        graph[name] = deps
    return graph


def _ancestors(name: str) -> set[str]:
    """The packages above ``name``: importing ``a.b.c`` runs ``a`` and ``a.b`` first, so the
    arrow from a package to its own submodule (``__init__`` re-exports) is not a cycle."""
    parts = name.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def _cycles(graph) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted;
    arrows from a module to a package above it are left out (see :func:`_ancestors`)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v] - _ancestors(v):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_the_walk_finds_every_module_file():
    """Nothing is missed: every ``.py`` file under the packages is a walked module."""
    files = {p.resolve() for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
             if "__pycache__" not in p.parts}
    assert files == {p.resolve() for p in MODULES.values()}
    assert {"sim.experiment.run", "sim.studies.seeds", "localization.motion"} <= set(MODULES)


def test_no_import_cycle_between_modules():
    cycles = _cycles(_graph())
    assert not cycles, "import cycles (each line: the modules that import each other):\n" + \
        "\n".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_check_sees_a_cycle(tmp_path):
    """The check itself: a function-level relative import is an arrow (the old
    ``run`` <-> ``seeds`` cycle ran through one), two modules that import each other are a
    cycle, an arrow up to a package's own ``__init__`` is not."""
    src = tmp_path / "run.py"
    src.write_text("import numpy\n\ndef f():\n    from .seeds import study\n"
                   "    from ..config import SceneConfig\n")
    deps = _imported("sim.experiment.run", src)
    assert {"sim.experiment.seeds", "sim.experiment.seeds.study", "sim.config",
            "sim.config.SceneConfig", "numpy"} <= deps
    g = {"a": {"a.b"}, "a.b": {"a", "a.c"}, "a.c": set(), "x": {"y"}, "y": {"z"}, "z": {"x"}}
    assert _cycles(g) == [["x", "y", "z"]]


@pytest.mark.parametrize("forbidden", ["mujoco", "sim"])
def test_localization_imports_neither_mujoco_nor_sim(forbidden):
    offenders = {name: sorted(t for t in _imported(name, path)
                              if t == forbidden or t.startswith(forbidden + "."))
                 for name, path in MODULES.items() if name.split(".")[0] == "localization"}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"localization must not import {forbidden}: {offenders}"
