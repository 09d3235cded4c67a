"""The layers read bottom-up: core <- identification, tuning (siblings) <- app.

An AST walk over every module's imports (top-level and function-level alike, so a lazy
import cannot hide an upward edge) checks:

- the core (``hydroarc_jax``) imports neither ``identification``, ``tuning`` nor the app
  (``hydroarc``, the command and the pipeline);
- ``identification`` never imports ``tuning`` (or the app), nor a controller, and ``tuning``
  never imports ``identification`` (or the app);
- no two modules of one package import each other (no circle, lazy or not).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hydroarc_jax", "identification", "tuning", "hydroarc")


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, name: str | None = None) -> set[str]:
    """Absolute names of every module ``path`` (module ``name``) imports, relative imports
    resolved."""
    name = name or _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    return out


def _graph() -> dict[str, set[str]]:
    graph = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            graph[_module_name(path)] = _imports(path)
    return graph


def _layer(module: str) -> str:
    top = module.split(".")[0]
    return "app" if top == "hydroarc" else top


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def test_the_import_graph_reads_bottom_up():
    allowed = {
        "hydroarc_jax": {"hydroarc_jax"},
        "identification": {"hydroarc_jax", "identification"},
        "tuning": {"hydroarc_jax", "tuning"},
        "app": {"hydroarc_jax", "identification", "tuning", "app"},
    }
    bad = []
    for module, imports in _graph().items():
        layer = _layer(module)
        for imp in imports:
            if not any(_under(imp, p) for p in PACKAGES):
                continue  # numpy, jax, the standard library ...
            target = _layer(imp)
            if target not in allowed[layer]:
                bad.append(f"{module} ({layer}) imports {imp} ({target})")
    assert not bad, "upward or sideways imports:\n" + "\n".join(sorted(bad))


def test_identification_needs_no_controller():
    bad = [f"{m} imports {i}" for m, imps in _graph().items() if _layer(m) == "identification"
           for i in imps if _under(i, "hydroarc_jax.controllers") or _under(i, "hydroarc_jax.rollout")]
    assert not bad, bad


def test_no_import_circle():
    graph = _graph()
    modules = set(graph)
    edges = {m: {i for i in imps if i in modules and i != m} for m, imps in graph.items()}
    # A package's __init__ re-exporting its own modules is not a circle of the design.
    for m in edges:
        edges[m] = {i for i in edges[m] if not _under(m, i)}
    cycles = []
    state = {}

    def visit(m, stack):
        state[m] = 1
        for n in edges[m]:
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_the_walk_sees_upward_imports(tmp_path):
    """The check itself can fail: a core module with a lazy upward import is caught."""
    src = "def f():\n    from tuning.sweep import sweep_grid\n    from hydroarc import cli\n"
    path = tmp_path / "probe.py"
    path.write_text(src)
    imports = _imports(path, "hydroarc_jax.controllers.probe")
    assert "tuning.sweep" in imports and "hydroarc" in imports
    assert _layer("tuning.sweep") == "tuning" and _layer("hydroarc.cli") == "app"


def test_packages_form_no_circle():
    """At package level, ``__init__`` modules included: no package imports one that imports
    it (the app used to live inside the core and import the packages that import the core)."""
    graph = _graph()
    edges = {}
    for module, imports in graph.items():
        src = module.split(".")[0]
        for imp in imports:
            dst = imp.split(".")[0]
            if dst in PACKAGES and dst != src:
                edges.setdefault(src, set()).add(dst)
    reach = {p: set(edges.get(p, ())) for p in PACKAGES}
    changed = True
    while changed:
        changed = False
        for p in PACKAGES:
            more = set().union(*(reach[q] for q in reach[p])) - reach[p]
            if more:
                reach[p] |= more
                changed = True
    circles = sorted(p for p in PACKAGES if p in reach[p])
    assert not circles, f"packages in an import circle: {circles} ({edges})"
