"""The encoder modules import one another without a circle (every import statement, lazy ones included)."""
from __future__ import annotations

import ast
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ENCODERS = ROOT / "pipeline" / "encoders"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(node: ast.AST, importer: str, is_package: bool) -> list[str]:
    """Module names an import statement may load: the module itself and, for `from M import x`, M.x."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:  # relative: resolve against the importer's package
        package = importer.split(".") if is_package else importer.split(".")[:-1]
        base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
    return [base] + [f"{base}.{alias.name}" for alias in node.names]


def encoder_import_graph() -> dict[str, set[str]]:
    """Each pipeline.encoders module and the pipeline.encoders modules it imports."""
    paths = {_module_name(p): p for p in ENCODERS.rglob("*.py")}
    graph = {}
    for name, path in paths.items():
        nodes = ast.walk(ast.parse(path.read_text(), str(path)))
        targets = {t for n in nodes for t in _imported(n, name, path.name == "__init__.py")}
        graph[name] = {t for t in targets if t in paths and t != name}
    return graph


def test_no_import_circle_among_encoder_modules():
    graph = encoder_import_graph()
    assert "pipeline.encoders.vqwav2vec.model" in graph["pipeline.encoders.vqwav2vec.trainer"]
    try:
        tuple(TopologicalSorter(graph).static_order())
    except CycleError as exc:
        raise AssertionError(f"import circle: {' -> '.join(exc.args[1])}") from None
