"""The package's import graph has no cycle: the arrows run one way (docs/architecture.md).

Every `import` counts, at module level or inside a function (a lazy import still ties the two
modules together). `from pkg import sub` is an edge to the submodule `pkg.sub` only; importing a
package's submodule runs the package's `__init__` anyway, so that implicit edge is not counted.
Not seen: modules imported by a computed name (`importlib.import_module` in the lazy registries
`suites._MODULES`, `experts._MODULES` and `demos.generate`), which keep simulators and SB3 unloaded.
Run `python tests/test_imports.py` to print the graph's cycles (nothing when there is none).
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mbabench"


def modules(package: Path = PACKAGE) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package's __init__)."""
    found = {}
    for path in sorted(package.rglob("*.py")):
        parts = list(path.relative_to(package.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        found[".".join(parts[:-1] if is_pkg else parts)] = (path, is_pkg)
    return found


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """Module -> the package modules it imports."""
    mods = modules(package)

    def owner(name: str) -> str | None:  # the longest package module that `name` names or lies in
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, (path, is_pkg) in mods.items():
        here = mod if is_pkg else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            else:
                continue
            for target in targets:
                dep = owner(target)
                if dep and dep != mod:
                    graph[mod].add(dep)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_package_has_no_import_cycle():
    assert cycles(import_graph()) == []


def test_policies_and_suites_do_not_import_each_other():
    """The observation dict and the action chunk are the whole interface (docs/architecture.md)."""
    graph = import_graph()
    for mod, deps in graph.items():
        if mod.startswith("mbabench.policies"):
            assert not {d for d in deps if d.startswith(("mbabench.suites", "mbabench.demos", "mbabench.experts"))}, mod
        if mod.startswith("mbabench.suites"):
            assert not {d for d in deps if d.startswith(("mbabench.policies", "mbabench.demos", "mbabench.train",
                                                          "mbabench.evaluate", "mbabench.experts"))}, mod


def test_the_cycle_check_finds_a_cycle(tmp_path):
    pkg = tmp_path / "mbabench"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from mbabench.sub import b\n")
    (pkg / "a.py").write_text("def f():\n    from mbabench.sub.b import g\n")
    (pkg / "sub" / "b.py").write_text("from .. import a\n")
    (pkg / "c.py").write_text("from mbabench import a\n")
    assert cycles(import_graph(pkg)) == [["mbabench.a", "mbabench.sub.b"]]


if __name__ == "__main__":
    for component in cycles(import_graph()):
        print(" <-> ".join(component))
