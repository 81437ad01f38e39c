"""The package layout, read from the source files (ast): the library core imports none of the
installed subpackages (bench, parity, offline, nodes) nor rclpy; bench may import parity but
parity never imports bench, so there is no cycle between them."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# installed package name -> its folder in the repository (pyproject.toml [tool.setuptools] package-dir)
ROOTS = {"ocra_torch": "ocra_torch", "ocra_torch.bench": "bench", "ocra_torch.parity": "parity", "ocra_torch.offline": "offline",
         "ocra_torch.nodes": "nodes"}  # fmt: skip
# subpackages inside ocra_torch/ that are not the core either
NOT_CORE_INSIDE = ("ocra_torch.tracking", "ocra_torch.viz")
APP_PACKAGES = ("ocra_torch.bench", "ocra_torch.parity", "ocra_torch.offline", "ocra_torch.nodes")
# the command front end dispatches to every subpackage, each only inside its subcommand
FRONT_END = "ocra_torch.app.cli"


def _module_name(package: str, folder: Path, path: Path) -> str:
    parts = list(path.relative_to(folder).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([package, *parts])


def _modules(package: str) -> dict[str, Path]:
    folder = REPO / ROOTS[package]
    return {_module_name(package, folder, p): p for p in sorted(folder.rglob("*.py"))}


def _in(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def imports(module: str, path: Path) -> list[tuple[str, bool]]:
    """``(imported module, at module level)`` for every import statement of the file; relative
    imports resolved against ``module``; ``from X import y`` yields ``X`` and ``X.y``."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    top_level = {id(n) for n in tree.body}
    # statements under a module-level if/try (TYPE_CHECKING, optional imports) still run at import
    for n in tree.body:
        if isinstance(n, (ast.If, ast.Try)):
            top_level |= {id(c) for c in ast.walk(n)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in top_level) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - node.level + 1]
                target = ".".join(anchor + ([node.module] if node.module else []))
            else:
                target = node.module
            out.append((target, id(node) in top_level))
            out += [(f"{target}.{a.name}", id(node) in top_level) for a in node.names]
    return out


@pytest.fixture(scope="module")
def graph() -> dict[str, list[tuple[str, bool]]]:
    mods = {}
    for package in ROOTS:
        mods.update(_modules(package))
    return {m: imports(m, p) for m, p in mods.items()}


def _core(graph) -> list[str]:
    return [m for m in graph if _in(m, "ocra_torch") and not any(_in(m, p) for p in NOT_CORE_INSIDE + APP_PACKAGES)]


def test_the_scan_sees_the_modules_and_their_imports(graph):
    core = _core(graph)
    # not vacuous: the scan found the core, both packages, and imports of each kind
    for m in ("ocra_torch.loss.objective", "ocra_torch.model.robot", "ocra_torch.solvers.lbfgs", "ocra_torch.app.cli"):
        assert m in core
    assert len(core) >= 20
    for m in ("ocra_torch.bench", "ocra_torch.bench.run", "ocra_torch.bench.quality", "ocra_torch.parity.compare",
              "ocra_torch.parity.inputs"):  # fmt: skip
        assert m in graph
    assert ("ocra_torch.model.robot", True) in graph["ocra_torch.loss.objective"]  # relative, module level
    assert ("ocra_torch.bench.cli", False) in graph[FRONT_END]  # relative, inside a function
    assert ("ocra_torch.parity.compare", False) in graph["ocra_torch.bench.run"]  # two levels up, lazy


def test_core_imports_no_subpackage_and_no_rclpy(graph):
    bad = []
    for m in _core(graph):
        for target, top in graph[m]:
            if any(_in(target, p) for p in APP_PACKAGES) and (m != FRONT_END or top):
                bad.append(f"{m} imports {target}")
            if _in(target, "rclpy"):
                bad.append(f"{m} imports {target}")
    assert not bad, "the library core must not depend on the applications: " + "; ".join(bad)


def test_bench_imports_parity_never_the_other_way(graph):
    """The one direction: bench -> parity (the reference, parity.inputs); parity -> bench none."""
    parity_to_bench = [(m, t) for m, ims in graph.items() if _in(m, "ocra_torch.parity") for t, _ in ims if _in(t, "ocra_torch.bench")]
    bench_to_parity = [(m, t) for m, ims in graph.items() if _in(m, "ocra_torch.bench") for t, _ in ims if _in(t, "ocra_torch.parity")]
    assert not parity_to_bench, f"parity must not import bench (cycle): {parity_to_bench}"
    assert bench_to_parity  # the direction that exists


def test_no_import_cycle_among_bench_and_parity_modules(graph):
    """No cycle among the modules of bench and parity (lazy imports included)."""
    nodes = [m for m in graph if _in(m, "ocra_torch.bench") or _in(m, "ocra_torch.parity")]
    edges = {m: {t for t, _ in graph[m] if t in graph and t != m and t in nodes} for m in nodes}
    # a package's __init__ runs before its submodules: importing a.b imports a
    for m in nodes:
        for t in list(edges[m]):
            parent = t.rsplit(".", 1)[0]
            if parent in edges and parent != m and not _in(m, parent):
                edges[m].add(parent)
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for t in edges[m]:
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(t):] + [t]))
            if t not in state:
                visit(t)
        path.pop()
        state[m] = 2

    for m in nodes:
        if m not in state:
            visit(m)
    assert len(state) == len(nodes) >= 10


def test_pyproject_installs_the_folders_as_these_packages():
    tomllib = pytest.importorskip("tomllib") if sys.version_info < (3, 11) else __import__("tomllib")
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert all(cfg["package-dir"][pkg] == folder for pkg, folder in ROOTS.items())
    assert set(ROOTS) <= set(cfg["packages"])
