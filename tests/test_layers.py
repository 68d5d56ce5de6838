"""The package's layers (jgran/__init__.py's docstring): no import circle between modules, and no
module imports from a layer above its own — read from the source (ast), lazy imports inside
functions included (issue 25)."""

import ast
import pathlib

import jgran

ORDER = ("core", "integrate", "analysis", "theory", "files", "plots", "particles", "apps", "cli")  # bottom to top
ROOT = pathlib.Path(jgran.__file__).parent


def _name(path):
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_name(p): p for p in ROOT.rglob("*.py")}


def _targets(module, node, is_package):
    """The jgran modules an import statement names (a `from pkg import name` of a submodule: that module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] == "jgran"]
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join(base + ([node.module] if node.module else []))
    else:
        target = node.module or ""
    if target.split(".")[0] != "jgran":
        return []
    return [f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else target for a in node.names]


def import_graph() -> dict:
    graph = {}
    for module, path in MODULES.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for t in _targets(module, node, path.name == "__init__.py"):
                    while t not in MODULES and "." in t:
                        t = t.rsplit(".", 1)[0]
                    if t != module and t in MODULES:
                        deps.add(t)
        graph[module] = deps
    return graph


def layer(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ORDER else None


def circles(graph) -> list:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_the_checker_sees_imports_circles_and_layers():
    graph = import_graph()
    assert "jgran.core.grid" in graph["jgran.integrate.solve"]  # `from ..core.grid import Grid`
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert layer("jgran.plots.plot") == "plots" and layer("jgran") is None


def test_no_import_circle():
    assert circles(import_graph()) == []


def test_no_module_imports_from_a_layer_above_its_own():
    upward = [f"{m} -> {d}" for m, deps in sorted(import_graph().items()) for d in sorted(deps)
              if layer(m) and layer(d) and ORDER.index(layer(d)) > ORDER.index(layer(m))]
    assert upward == []
