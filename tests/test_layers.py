"""The design card's layers, held over the import graph (every ``import``, also those inside functions):
``workflows`` → ``gtr``, ``storage``; ``storage`` → ``gtr``; ``gtr`` (the algorithms) never imports
``workflows``, ``storage``, Ray, zarr or Hydra, its modules import one another without a cycle, and its
packages keep the order of ``GTR_LAYERS``."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

ROOT = Path(__file__).resolve().parents[1]
OUTER_LAYERS = {"workflows", "storage", "ray", "zarr", "hydra", "omegaconf"}

# gtr's packages (and top-level modules), lowest first: each imports only from layers below its own, or
# from itself. ``tracking`` and ``pgo`` share a layer and may use each other: the tracker drives loop
# closure, and the loop closure and spin graph reuse the tracker's models and matchers (their modules
# still import one another without a cycle).
GTR_LAYERS = [
    {"errors", "geometry", "lie", "lm", "results"},          # pose algebra, solvers, errors, result types
    {"io", "splat", "prompt_mask"},                           # sequences on disk, the 3DGS engine, first masks
    {"metrics", "tracking", "pgo", "recon", "viz"},           # evaluation, the online tracker, PGO, meshes
    {"synth"},                                                # the generator (draws pose graphs from pgo)
]
SHARED_LAYER = {frozenset({"tracking", "pgo"})}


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


def layer_order_violations(graph: dict[str, set[str]], layers: list[set[str]],
                           shared: set[frozenset[str]]) -> list[str]:
    """``package -> package`` for every import of gtr's that goes to its own layer or above (``shared``
    pairs excepted), and ``package -> ?`` for a package no layer names."""
    rank = {name: level for level, names in enumerate(layers) for name in names}
    found = set()
    for module, names in graph.items():
        parts = module.split(".")
        if len(parts) < 2:
            continue
        source = parts[1]
        for name in names:
            target_parts = name.split(".")
            if target_parts[0] != "gtr" or len(target_parts) < 2 or target_parts[1] == source:
                continue
            target = target_parts[1]
            if source not in rank or target not in rank:
                found.add(f"{source if source not in rank else target} -> ?")
            elif rank[target] >= rank[source] and frozenset({source, target}) not in shared:
                found.add(f"{source} -> {target}")
    return sorted(found)


def test_gtr_never_imports_the_outer_layers():
    assert layer_violations(module_imports(ROOT, "gtr"), OUTER_LAYERS) == []


def test_storage_never_imports_workflows_ray_or_hydra():
    assert layer_violations(module_imports(ROOT, "storage"), {"workflows", "ray", "hydra", "omegaconf"}) == []


def test_gtr_modules_import_one_another_without_a_cycle():
    assert import_cycles(module_imports(ROOT, "gtr")) == []


def test_gtr_packages_keep_their_layer_order():
    assert layer_order_violations(module_imports(ROOT, "gtr"), GTR_LAYERS, SHARED_LAYER) == []


def test_the_layer_order_check_catches_an_import_upward_and_an_unnamed_package(tmp_path):
    """A pose-algebra module that imported the tracker, or a new package no layer names, fails the test above."""
    package = tmp_path / "gtr"
    for sub in ("tracking", "pgo", "newpkg"):
        (package / sub).mkdir(parents=True)
        (package / sub / "__init__.py").write_text("")
    (package / "__init__.py").write_text("")
    (package / "lie.py").write_text("def exp():\n    from gtr.tracking.direct import align\n")
    (package / "tracking" / "direct.py").write_text("from gtr.pgo.graph import EdgeMatches\nfrom gtr.lie import exp\n")
    (package / "pgo" / "graph.py").write_text("from gtr.tracking import direct\n")
    (package / "newpkg" / "a.py").write_text("from gtr.lie import exp\n")
    graph = module_imports(tmp_path, "gtr")
    assert layer_order_violations(graph, GTR_LAYERS, SHARED_LAYER) == ["lie -> tracking", "newpkg -> ?"]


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


def test_no_module_in_gtr_is_over_450_lines():
    """Issue 18's bound on a module's size: one that grows past it gets split by stage (session 29 split the
    spin graph's print strips off ``gtr/pgo/spin.py``, which had grown to 625 lines)."""
    long = {str(path.relative_to(ROOT)): n for path in (ROOT / "gtr").rglob("*.py")
            if (n := len(path.read_text().splitlines())) > 450}
    assert not long, long
