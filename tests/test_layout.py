"""The package layout: no import circles, imports only down the layers, docstrings and the
README's module table that follow the files (measured from the source, no imports run)."""

from __future__ import annotations

import ast
import pathlib

import vkhex

ROOT = pathlib.Path(vkhex.__file__).resolve().parent
# Which vkhex sub-packages each layer may import (besides itself). "learn" and the entry
# points outside vkhex/ may import everything.
ALLOWED = {
    "robot": {"constants", "layout"},
    "sim": {"constants", "layout", "robot"},
    "deploy": {"constants", "layout", "robot"},
    "viz": {"constants", "layout"},
}


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


MODULES = {_module_name(p): p for p in ROOT.rglob("*.py")}


def _imports(path: pathlib.Path) -> set[str]:
    """vkhex modules a file imports, at any depth (function-level imports included);
    ``from pkg import sub`` counts as importing ``pkg.sub`` when that is a module."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in MODULES}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module in MODULES:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in MODULES else node.module)
    return out


GRAPH = {name: _imports(path) - {name} for name, path in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_check_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"]]


def test_no_import_circles():
    assert len(MODULES) > 30 and "vkhex.learn.experiment" in MODULES
    assert _cycles(GRAPH) == []


def test_experiment_imports_no_backend():
    assert not GRAPH["vkhex.learn.experiment"] & {"vkhex.learn.ppo", "vkhex.learn.offpolicy_runner"}


def test_layers_import_only_downward():
    for name, deps in GRAPH.items():
        layer = name.split(".")[1] if name.count(".") >= 1 else None
        if layer not in ALLOWED:
            continue
        for dep in deps:
            target = dep.split(".")[1] if dep.count(".") >= 1 else "vkhex"
            assert target in ALLOWED[layer] | {layer}, f"{name} imports {dep}"


def test_package_docstrings_list_their_modules():
    for init in ROOT.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        entries = {p.name for p in init.parent.glob("*.py") if p.name != "__init__.py"}
        entries |= {f"{p.name}/" for p in init.parent.iterdir() if (p / "__init__.py").exists()}
        missing = [e for e in sorted(entries) if e not in doc]
        assert not missing, f"{init.parent.name}/__init__.py docstring lacks {missing}"


def test_readme_module_table_names_every_package():
    readme = (ROOT.parent / "README.md").read_text()
    for init in ROOT.glob("*/__init__.py"):
        assert f"`vkhex/{init.parent.name}/" in readme, init.parent.name
