"""The layering ARCHITECTURE.md describes: imports point one way (between the layers, and between the pipeline's
stages in the order data flows), no module imports itself round a circle, flows name no encoder kind and render
no plots, and the contract's numbers are written only in pipeline/contract.py."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("pipeline", "schemas", "warehouse", "flows", "gesturedb")  # each may import only those before it
KIND_NAMES = ("gesture_vqvae", "phase_pae", "audio_units_mfcc", "audio_units_vqwav2vec", "text_minilm",
              "fgd_autoencoder")
# 16 kHz, 4 s of samples, 398 steps, 320 units, 135 pose values, 384 text values: the contract's own numbers
CONTRACT_NUMBERS = {16000, 64000, 398, 320, 135, 384}
# The pipeline's stages in the order data flows, bottom first: a stage's modules may import their own stage and
# the stages before it, never one after it (formats read files, motion computes on what they read, a dataset's
# recipe uses both, encoders train on datasets' takes, the search runs on encoded takes, evaluation scores what
# the search made, preview draws any of it).
STAGES = ("formats", "motion", "datasets", "encoders", "search", "evaluation", "preview")
# The base every module may import (and which imports no stage): the contract's numbers and the input errors.
BASE = ("contract", "errors")
# Tools above all stages: `pipeline/demo` writes a demo corpus and synthetic databases with whatever stage it
# needs (a BEAT-format corpus, search databases), so it may import every stage; no stage may import a tool.
TOOLS = ("demo",)


def _modules(layer: str) -> list[Path]:
    return sorted((ROOT / layer).rglob("*.py"))


def _module_name(path: Path) -> str:
    """The dotted name a file imports as (`pipeline/datasets/beat/__init__.py` -> `pipeline.datasets.beat`)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported_names(path: Path) -> set[str]:
    """Every dotted name a module imports, at any depth of the file (lazy and TYPE_CHECKING imports included):
    `import a.b` gives a.b; `from a.b import c` gives a.b.c (a module or a name in a.b: callers resolve it);
    relative imports are resolved against the module's package."""
    package = _module_name(path) if path.name == "__init__.py" else _module_name(path).rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            found |= {f"{base}.{alias.name}" for alias in node.names}
    return found


def _imports(path: Path) -> set[str]:
    """Top-level packages a module imports (at any depth of the file, lazy imports included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize("layer", LAYERS)
def test_imports_point_down_the_layers(layer):
    allowed = set(LAYERS[: LAYERS.index(layer) + 1])
    bad = {str(p.relative_to(ROOT)): sorted((_imports(p) & set(LAYERS)) - allowed) for p in _modules(layer)}
    assert {k: v for k, v in bad.items() if v} == {}


def test_pipeline_stages_import_no_catalog_or_orchestration():
    for path in _modules("pipeline"):
        assert not _imports(path) & {"prefect", "duckdb"}, path  # pyarrow parses CSV in formats/bvh.py


def _string_constants(path: Path) -> set[str]:
    return {n.value for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant)
            and isinstance(n.value, str)}


@pytest.mark.parametrize("layer", ["flows", "gesturedb"])
def test_flows_and_commands_name_no_encoder_kind_and_flows_draw_nothing(layer):
    for path in _modules(layer):
        assert not _string_constants(path) & set(KIND_NAMES), f"{path} dispatches on an encoder kind"
        if layer == "flows":
            assert not _imports(path) & {"matplotlib"}, path
            assert "gesturedb.plots" not in path.read_text(), path


@pytest.mark.parametrize("layer", ["flows", "warehouse", "schemas", "gesturedb"])
def test_contract_numbers_are_not_written_outside_the_contract(layer):
    for path in _modules(layer):
        numbers = {n.value for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Constant)
                   and type(n.value) is int}
        assert not numbers & CONTRACT_NUMBERS, f"{path} writes {sorted(numbers & CONTRACT_NUMBERS)}"


def test_one_module_defines_the_pipeline_version():
    defining = [p for layer in LAYERS for p in _modules(layer)
                if any(isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "PIPELINE_VERSION"
                                                         for t in n.targets)
                       for n in ast.parse(p.read_text()).body)]
    assert [str(p.relative_to(ROOT)) for p in defining] == ["pipeline/contract.py"]


def _stage(dotted: str) -> str | None:
    """The pipeline stage (or base module, or tool) a dotted name under `pipeline` belongs to, else None."""
    parts = dotted.split(".")
    return parts[1] if parts[0] == "pipeline" and len(parts) > 1 else None


def test_every_pipeline_module_is_in_a_stage_the_order_knows():
    kinds = {_stage(_module_name(p)) for p in _modules("pipeline") if p != ROOT / "pipeline" / "__init__.py"}
    assert kinds <= set(STAGES) | set(BASE) | set(TOOLS), sorted(kinds - set(STAGES) - set(BASE) - set(TOOLS))


def test_pipeline_stages_import_only_their_own_stage_and_those_below():
    bad = {}
    for path in _modules("pipeline"):
        own = _stage(_module_name(path))
        if own in TOOLS:
            allowed = set(STAGES) | set(BASE) | set(TOOLS)
        elif own in STAGES:
            allowed = set(STAGES[: STAGES.index(own) + 1]) | set(BASE)
        else:  # the base itself and pipeline/__init__.py
            allowed = set(BASE)
        wrong = sorted(name for name in _imported_names(path)
                       if _stage(name) is not None and _stage(name) not in allowed)
        if wrong:
            bad[str(path.relative_to(ROOT))] = wrong
    assert bad == {}, f"pipeline stages are {' -> '.join(STAGES)} (bottom first); these import upwards: {bad}"


def _import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports. An edge is an import written in the code; a package's own
    __init__ running before its submodule is Python's doing, not an edge (it would make every package a circle)."""
    files = {_module_name(p): p for layer in LAYERS for p in _modules(layer)}

    def resolve(name: str) -> str | None:  # the longest prefix that is a module of the project
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    return {module: {m for m in map(resolve, _imported_names(path)) if m is not None and m != module}
            for module, path in files.items()}


def _circles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:  # a depth-first walk without recursion: the graph has hundreds of modules
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    circles.append(frozenset(component))
    return circles


def test_circle_finder_finds_a_circle_and_none_in_a_chain():
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset("abc")]
    assert _circles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_no_module_imports_itself_round_a_circle():
    circles = [sorted(c) for c in _circles(_import_graph())]
    assert circles == [], f"import circles (each: the modules that import one another round): {circles}"
