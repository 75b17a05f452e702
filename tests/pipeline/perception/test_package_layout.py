"""pipeline/perception is organised in stage rooms with detect.py on top: read every module's imports
with ``ast`` (TYPE_CHECKING and function-level imports included, they are cycles all the same) and
check that the intra-package import graph has no cycle and that only the orchestration-level
modules import the orchestrator."""

from __future__ import annotations

import ast
from pathlib import Path

import pipeline.perception as perception

PACKAGE = "pipeline.perception"
ROOT = Path(perception.__file__).resolve().parent
# what may import pipeline.perception.detect: the command line, the capture runner and the benchmark
ORCHESTRATION = {f"{PACKAGE}.capture_detect", f"{PACKAGE}.detect_cmd", f"{PACKAGE}.timing"}
STAGE_ROOMS = ("frames", "plane", "boxes", "cluster", "refine", "fuse", "detectors")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join([PACKAGE, *parts])


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of the package that ``name`` imports (a ``from pkg import mod`` counts as mod)."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            targets = [module] + [f"{module}.{alias.name}" for alias in node.names]
        else:
            continue
        for target in targets:
            if target in known and target != name:
                found.add(target)
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    known = set(modules)
    return {name: _imports(name, path, known) for name, path in modules.items()}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_graph_is_read_from_the_real_package():
    graph = _graph()
    # the reader must see the edges the package really has, or "acyclic" proves nothing
    assert f"{PACKAGE}.config" in graph[f"{PACKAGE}.plane.door_plane"]
    assert f"{PACKAGE}.plane.ransac" in graph[f"{PACKAGE}.boxes.proposals"]
    assert f"{PACKAGE}.detect" in graph[f"{PACKAGE}.timing"]  # a function-level `from . import detect`
    assert f"{PACKAGE}.refine.refine" in graph[f"{PACKAGE}.detect"]


def test_the_cycle_finder_finds_a_cycle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_inside_the_perception_package():
    cycle = _find_cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_only_the_orchestration_modules_import_detect():
    graph = _graph()
    importers = {name for name, deps in graph.items() if f"{PACKAGE}.detect" in deps}
    assert importers <= ORCHESTRATION, f"stages importing the orchestrator: {sorted(importers - ORCHESTRATION)}"


def test_every_stage_room_is_a_package():
    # pyproject's packages.find ships only folders with an __init__.py
    for room in STAGE_ROOMS:
        assert (ROOT / room / "__init__.py").is_file(), room
    for folder in (p for p in ROOT.rglob("*") if p.is_dir() and any(p.glob("*.py"))):
        assert (folder / "__init__.py").is_file(), f"{folder} has modules but no __init__.py"


def test_stages_import_no_orchestration_module():
    # a stage room reads the shared modules (config, context, estimate) and other rooms, never the
    # modules that sequence the stages or run them from files
    top = {f"{PACKAGE}.detect"} | ORCHESTRATION
    graph = _graph()
    for name, deps in graph.items():
        if any(name.startswith(f"{PACKAGE}.{room}") for room in STAGE_ROOMS):
            assert not deps & top, f"{name} imports {sorted(deps & top)}"
