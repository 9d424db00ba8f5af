"""The design card's layers, held over the import graph (every ``import``, also those inside functions):
``workflows`` → ``gtr``, ``storage``; ``storage`` → ``gtr``; ``gtr`` (the algorithms) never imports
``workflows``, ``storage``, Ray, zarr or Hydra, and its modules import one another without a cycle."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parents[1]
OUTER_LAYERS = {"workflows", "storage", "ray", "zarr", "hydra", "omegaconf"}


def module_imports(root: Path, package: str) -> dict[str, set[str]]:
    """Dotted module name -> the absolute names it imports, for every module under ``root / package``."""
    graph = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        name = ".".join(parts[:-1] if is_package else parts)
        names = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: resolved against this module's package
                    anchor = name.split(".")[: len(name.split(".")) - node.level + (1 if is_package else 0)]
                    base = ".".join(anchor + ([base] if base else []))
                names.add(base)
                names.update(f"{base}.{alias.name}" for alias in node.names)
        graph[name] = names
    return graph


def layer_violations(graph: dict[str, set[str]], forbidden: set[str]) -> list[str]:
    """``module -> name`` for every imported name whose top-level package is in ``forbidden``."""
    return sorted(f"{module} -> {name}" for module, names in graph.items() for name in names
                  if name.split(".")[0] in forbidden)


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Cycles among the modules of the graph (imports of names inside a module count as the module)."""
    edges = nx.DiGraph()
    edges.add_nodes_from(graph)
    for module, names in graph.items():
        for name in names:
            target = name if name in graph else name.rpartition(".")[0]
            if target in graph and target != module:
                edges.add_edge(module, target)
    return [sorted(cycle) for cycle in nx.simple_cycles(edges)]


def test_gtr_never_imports_the_outer_layers():
    assert layer_violations(module_imports(ROOT, "gtr"), OUTER_LAYERS) == []


def test_storage_never_imports_workflows_ray_or_hydra():
    assert layer_violations(module_imports(ROOT, "storage"), {"workflows", "ray", "hydra", "omegaconf"}) == []


def test_gtr_modules_import_one_another_without_a_cycle():
    assert import_cycles(module_imports(ROOT, "gtr")) == []


def test_the_checks_catch_a_forbidden_import_and_a_cycle(tmp_path):
    """The checks themselves: a module of gtr that imported Ray inside a function, or two modules that
    imported each other (once ``gtr.splat`` ↔ ``gtr.tracking``), would fail the tests above."""
    package = tmp_path / "gtr"
    (package / "tracking").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "tracking" / "__init__.py").write_text("")
    (package / "tracking" / "tracker.py").write_text("def run():\n    import ray\n    from .model import fuse\n")
    (package / "tracking" / "model.py").write_text("from gtr.tracking.tracker import run\nfrom zarr import open\n")
    graph = module_imports(tmp_path, "gtr")
    assert layer_violations(graph, OUTER_LAYERS) == ["gtr.tracking.model -> zarr", "gtr.tracking.model -> zarr.open",
                                                     "gtr.tracking.tracker -> ray"]
    assert import_cycles(graph) == [["gtr.tracking.model", "gtr.tracking.tracker"]]
