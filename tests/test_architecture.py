"""The layout the design fixes: the control process imports neither the server nor experiments
(what both need lives where both may import it), and the project's modules import one another
without a cycle, anywhere: a function's lazy import counts, and importing a module counts as
importing the packages above it (their ``__init__`` runs first)."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("control", "server", "experiments", "web")


def _modules() -> dict[str, Path]:
    """Every module of the project's packages by dotted name (a package by its own name)."""
    found = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _imports(path: Path, package: list[str]) -> list[str]:
    """The dotted names ``path`` imports (``from a import b``: ``a`` and ``a.b``; relative
    imports resolved against ``package``), at module level or inside a function."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            found += [module, *(f"{module}.{alias.name}" for alias in node.names)]
    return found


def import_graph() -> dict[str, set[str]]:
    """Module -> the project's modules it imports, and the packages above those (not the
    packages above the module itself: they run before it)."""
    modules = _modules()

    def known(name: str) -> str | None:
        parts = name.split(".")
        for k in range(len(parts), 0, -1):
            if ".".join(parts[:k]) in modules:
                return ".".join(parts[:k])
        return None

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        edges = graph.setdefault(name, set())
        for imported in _imports(path, package):
            target = known(imported)
            if target is None or target == name or name.startswith(target + "."):
                continue  # not the project's, itself, or a package above it (already imported)
            edges.add(target)
            parts = target.split(".")
            for k in range(1, len(parts)):
                above = ".".join(parts[:k])
                if above in modules and not name.startswith(above + "."):
                    edges.add(above)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The graph's strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_control_imports_neither_the_server_nor_experiments() -> None:
    graph = import_graph()
    wrong = sorted(
        f"{name} -> {target}"
        for name, targets in graph.items()
        if name.split(".")[0] == "control"
        for target in targets
        if target.split(".")[0] in ("server", "experiments")
    )
    assert wrong == []


def test_the_project_has_no_import_cycle() -> None:
    assert cycles(import_graph()) == []


def test_the_cycle_finder_finds_a_cycle_hidden_by_a_lazy_import_or_a_package() -> None:
    """The checks above can fail: a two-module cycle, one closed through a package's
    ``__init__``, and a clean chain."""
    assert cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]
    assert cycles({"p": {"p.x"}, "p.x": {"q"}, "q": {"p"}}) == [["p", "p.x", "q"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_counts_lazy_imports_and_the_packages_above(tmp_path, monkeypatch) -> None:
    (tmp_path / "control" / "sub").mkdir(parents=True)
    (tmp_path / "control" / "__init__.py").write_text("")
    (tmp_path / "control" / "sub" / "__init__.py").write_text("")
    (tmp_path / "control" / "sub" / "leaf.py").write_text("def f():\n    from server.api import thing\n")
    (tmp_path / "server").mkdir()
    (tmp_path / "server" / "__init__.py").write_text("")
    (tmp_path / "server" / "api.py").write_text("from control.sub import leaf\n")
    (tmp_path / "control" / "sub" / "other.py").write_text("from . import leaf\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    graph = import_graph()
    assert graph["control.sub.leaf"] == {"server", "server.api"}
    assert graph["server.api"] == {"control", "control.sub", "control.sub.leaf"}
    assert graph["control.sub.other"] == {"control.sub.leaf"}
    assert cycles(graph) == [["control.sub.leaf", "server.api"]]


def test_the_control_process_boots_from_control_and_loads_nothing_of_the_server() -> None:
    """The supervisor starts ``python -m control.runtime.worker``: its start-up imports no
    module of ``server`` or ``experiments`` (before, it booted through ``server.cli``)."""
    import subprocess

    from server.supervisor import Supervisor

    supervisor = Supervisor(heartbeat_timeout_s=30.0)
    supervisor.start()
    try:
        assert supervisor.process is not None
        command = Path(f"/proc/{supervisor.process.pid}/cmdline").read_bytes().split(b"\0")
        assert command[1:3] == [b"-m", b"control.runtime.worker"]
    finally:
        supervisor.shutdown()
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "control.runtime.worker", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        cwd=ROOT,
    )
    assert "--stop-fd" in done.stdout
    loaded = [line.rsplit("|", 1)[-1].strip() for line in done.stderr.splitlines() if line.startswith("import time:")]
    assert "control.runtime.worker" in loaded
    assert [name for name in loaded if name.split(".")[0] in ("server", "experiments")] == []


def test_every_page_the_readme_and_the_docs_link_to_exists() -> None:
    """The README's and the docs pages' relative links (to files in the repository) resolve."""
    import re

    root = Path(__file__).resolve().parents[1]
    pages = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    missing = []
    for page in pages:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (page.parent / target).exists():
                missing.append(f"{page.relative_to(root)} -> {target}")
    assert missing == []
    assert len(pages) > 10
