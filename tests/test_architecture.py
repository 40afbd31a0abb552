"""The layering ARCHITECTURE.md describes: imports point one way, flows name no encoder kind and render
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


def _modules(layer: str) -> list[Path]:
    return sorted((ROOT / layer).rglob("*.py"))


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
