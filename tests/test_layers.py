"""The package's layers: dependencies point down (design: ../shared/design.md).

The model layer (``difftrans/render``) is pure JAX: it imports neither Mitsuba, the pass builders,
the ground truth, the fitter, the exporter nor the scene file parser (only the materials table for
the prior); the fitter never imports the exporter, study or bench; nothing below the CLI imports it.
No two modules import each other, directly or around a loop, counting imports inside functions
(a lazy import hides a cycle from Python, not from a reader).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "difftrans"


def _imports(path: Path, root: Path | None = None) -> set[str]:
    """Absolute module names a file imports (relative imports resolved against its package;
    ``root``: the top package's folder, default ``PKG``)."""
    tree = ast.parse(path.read_text())
    pkg = ".".join(path.relative_to((root or PKG).parent).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}
    return out


def _files(sub: str):
    return sorted((PKG / sub).rglob("*.py"))


def _forbidden(files, prefixes) -> list[str]:
    bad = []
    for f in files:
        for m in _imports(f):
            if any(m == p or m.startswith(p + ".") for p in prefixes):
                bad.append(f"{f.relative_to(PKG.parent)} imports {m}")
    return bad


UPWARD_FROM_MODELS = ["mitsuba", "drjit", "moderngl", "trimesh", "xatlas", "difftrans.passes",
                      "difftrans.truth", "difftrans.fit", "difftrans.export", "difftrans.study",
                      "difftrans.bench", "difftrans.cli", "difftrans.scene", "difftrans.meshes",
                      "difftrans.cache", "difftrans._env", "difftrans.paramsfile"]


def test_model_layer_is_pure_jax():
    assert _forbidden(_files("render"), UPWARD_FROM_MODELS) == []


@pytest.mark.parametrize("layer,above", [
    ("passes", ["difftrans.fit", "difftrans.export", "difftrans.study", "difftrans.bench", "difftrans.cli"]),
    ("truth", ["difftrans.render", "difftrans.passes", "difftrans.fit", "difftrans.export",
               "difftrans.study", "difftrans.bench", "difftrans.cli"]),
    ("fit", ["difftrans.export", "difftrans.study", "difftrans.bench", "difftrans.cli"]),
    ("export", ["difftrans.fit", "difftrans.study", "difftrans.bench", "difftrans.cli"]),
])
def test_no_upward_edges(layer, above):
    assert _forbidden(_files(layer), above) == []


def test_the_layer_check_can_fail(tmp_path):
    f = tmp_path / "difftrans" / "render" / "bad.py"
    f.parent.mkdir(parents=True)
    f.write_text("from ..fit import fitting\nimport mitsuba\n")
    global PKG
    old, PKG = PKG, tmp_path / "difftrans"
    try:
        assert len(_forbidden([f], UPWARD_FROM_MODELS)) >= 2
    finally:
        PKG = old


def _module_graph(pkg: Path) -> dict[str, set[str]]:
    """{module: the package's modules it imports}, every import counted (``_imports`` walks the
    whole tree, function bodies included); a ``from pkg import name`` resolves to the longest
    module prefix."""
    def name(f: Path) -> str:
        parts = f.relative_to(pkg.parent).with_suffix("").parts
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    files = {name(f): f for f in sorted(pkg.rglob("*.py"))}
    graph = {}
    for m, f in files.items():
        out = set()
        for t in _imports(f, pkg):
            while t and t not in files:
                t = t.rpartition(".")[0]
            # a package's own __init__ is imported by its submodules implicitly: not an edge
            if t and t != m and not m.startswith(t + "."):
                out.add(t)
        graph[m] = out
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (a module reaches another and
    is reached back), by reachability sets (the graph is small)."""
    reach = {}
    for m in graph:
        seen, todo = set(), [m]
        while todo:
            for n in graph[todo.pop()]:
                if n not in seen:
                    seen.add(n)
                    todo.append(n)
        reach[m] = seen
    comps, done = [], set()
    for m in sorted(graph):
        if m in done:
            continue
        comp = sorted({m} | {n for n in reach[m] if m in reach[n]})
        done |= set(comp)
        if len(comp) > 1:
            comps.append(comp)
    return comps


def test_no_import_cycle():
    assert _cycles(_module_graph(PKG)) == []


def test_the_cycle_check_can_fail(tmp_path):
    pkg = tmp_path / "difftrans"
    (pkg / "render").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "render" / "__init__.py").write_text("")
    (pkg / "render" / "a.py").write_text("from . import b\n")
    (pkg / "render" / "b.py").write_text("def f():\n    from .c import g\n")
    (pkg / "render" / "c.py").write_text("from .a import x\n")
    (pkg / "render" / "d.py").write_text("from . import a\n")
    assert _cycles(_module_graph(pkg)) == [["difftrans.render.a", "difftrans.render.b", "difftrans.render.c"]]
