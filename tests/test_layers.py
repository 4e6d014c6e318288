"""The import graph of calharp's modules has no cycle (every import counted, at module level or
inside a function): each module builds on those below it, models/base below models/io."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "calharp"


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = list(p.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _targets(mod: str, node: ast.Import | ast.ImportFrom, is_pkg: bool,
             mods: dict[str, Path]) -> list[str]:
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        if node.level:
            pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
            pkg = pkg[: len(pkg) - (node.level - 1)]
            base = ".".join(pkg + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        # "from . import x" imports the module x when there is one, else a name of the package
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    out = []
    for n in names:
        while n not in mods and "." in n:
            n = n.rsplit(".", 1)[0]
        if n in mods:
            out.append(n)
    return out


def import_graph() -> dict[str, set[str]]:
    """Module -> the calharp modules it imports. An import of one of its own packages
    (``from .. import __version__``) is left out: a package is run before its submodules."""
    mods = _modules()
    graph = {}
    for m, p in mods.items():
        is_pkg = p.name == "__init__.py"
        deps = set()
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                deps.update(d for d in _targets(m, node, is_pkg, mods)
                            if d != m and not m.startswith(d + "."))
        graph[m] = deps
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_checker_finds_a_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(g) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    graph = import_graph()
    assert "calharp.models.io" in graph["calharp.models"]  # the graph is read, not empty
    assert "calharp.models.base" in graph["calharp.models.io"]
    assert cycles(graph) == []


def test_the_command_line_is_on_top():
    """Nothing outside cli/ imports the command line."""
    graph = import_graph()
    up = sorted(m for m, deps in graph.items() if not m.startswith("calharp.cli")
                and any(d.startswith("calharp.cli") for d in deps) and m != "calharp.__main__")
    assert up == []
