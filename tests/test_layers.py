"""The import graph, read from the code's own imports (lazy ones included): no cycle between
modules, and no arrow against the layers (app/ on top; annotate/ and pretrain/; evaluation/;
matchers/ at the bottom). bench/ may use every layer but app/."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYER = {"matchers": 0, "evaluation": 1, "annotate": 2, "pretrain": 2, "app": 3}
UI_LIBRARIES = {"gradio", "viser", "rerun"}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, root: Path = ROOT) -> set[str]:
    """Every module ``path`` imports, at any depth of the file, relative ones resolved."""
    package = module_name(path, root).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            stem = ".".join([*base, node.module] if node.module else base)
            found.add(stem)
            found.update(f"{stem}.{alias.name}" for alias in node.names)
    return found


def graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the project modules it imports (a name that is a package's attribute, not a
    module, is kept out)."""
    files = {module_name(p, root): p for folder in LAYER for p in (root / folder).rglob("*.py")}
    return {
        name: {other for other in imports_of(path, root) if other in files and other != name}
        for name, path in files.items()
    }


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for other in sorted(edges[node]):
            if state.get(other) == 1:
                return path[path.index(other) :] + [other]
            if other not in state:
                cycle = visit(other, [*path, other])
                if cycle:
                    return cycle
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state:
            cycle = visit(node, [node])
            if cycle:
                return cycle
    return None


def test_no_import_cycles():
    cycle = find_cycle(graph())
    assert cycle is None, " -> ".join(cycle)


def test_imports_point_down_only():
    upward = [
        f"{name} -> {other}"
        for name, others in graph().items()
        for other in others
        if LAYER[other.split(".")[0]] >= LAYER[name.split(".")[0]]
        and other.split(".")[0] != name.split(".")[0]
    ]
    assert not upward, upward


def test_only_app_imports_the_interface_libraries():
    offenders = [
        f"{module_name(path)} imports {library}"
        for folder in ("matchers", "evaluation", "annotate", "pretrain", "bench")
        for path in (ROOT / folder).rglob("*.py")
        for library in UI_LIBRARIES
        if any(name.split(".")[0] == library for name in imports_of(path))
    ]
    assert not offenders, offenders


def test_bench_does_not_import_the_app():
    offenders = [
        path.name
        for path in (ROOT / "bench").glob("*.py")
        if any(name.split(".")[0] == "app" for name in imports_of(path))
    ]
    assert not offenders, offenders


def test_the_checker_finds_a_lazy_cycle_and_an_upward_import(tmp_path):
    for package in ("matchers", "app"):
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "matchers" / "a.py").write_text("def f():\n    from app.ui import build\n")
    (tmp_path / "app" / "ui.py").write_text("from matchers import a\n")
    edges = graph(tmp_path)
    assert edges["matchers.a"] == {"app.ui"}
    assert find_cycle(edges) == ["app.ui", "matchers.a", "app.ui"]
