"""The render package's layering: the ray casters and the worker pool know nothing of views or shading
(file sizes: tests/test_layers.py)."""

import ast
from pathlib import Path

import pytest

RENDER = Path(__file__).resolve().parents[2] / "hebbvision" / "render"
LOWER = ["raycast", "pool", "embree_backend", "embree_native", "warp_backend"]  # casters and the pool
UPPER = {"views", "shade_kernel", "shader", "fused", "renderer", "base"}  # shading, views, renderers


def imported_render_modules(path: Path) -> set[str]:
    """Names of the sibling modules ``path`` imports, anywhere in the file (``from .x import ...``)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            names.add((node.module or "").split(".")[0])
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("hebbvision.render."):
            names.add(node.module.split(".")[2])
    return names


@pytest.mark.parametrize("module", LOWER)
def test_casters_and_pool_import_no_view_or_shading_code(module):
    assert not imported_render_modules(RENDER / f"{module}.py") & UPPER


def test_pool_knows_no_caster():
    assert imported_render_modules(RENDER / "pool.py") == set()
