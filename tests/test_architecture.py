"""The layout the design fixes: the control process imports neither the server nor experiments
(what both need lives where both may import it), anywhere, a function's lazy import included."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append(node.module)
    return found


def test_control_imports_neither_the_server_nor_experiments() -> None:
    wrong = [f"{path.relative_to(ROOT)}: {name}" for path in sorted((ROOT / "control").rglob("*.py")) for name in _imports(path) if name.split(".")[0] in ("server", "experiments")]
    assert wrong == []
