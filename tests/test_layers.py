"""The package's imports go down the data flow: no module imports a higher layer, none in a circle.

Every ``import`` in ``colonmatch/`` counts, also those inside functions (a lazy import is
still a dependency). Layers, bottom up (docs/design.md):

    base      errors, settings, threads, transforms, and the package's face (colonmatch/
              __init__.py: the version and names loaded lazily, no import statement)
    io        file formats: CT, video, PLY, poses, intrinsics, ...
    stages    ctc, recon, registration, render, phantom, calib
    scoring   the score table, answers and exports
    run       case and result folders, the whole pipeline, batch, report
    viewer    the browser viewer
    cli       the command line
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "colonmatch"
LAYERS = {
    "base": 0, "io": 1, "stages": 2, "scoring": 3, "run": 4, "viewer": 5, "cli": 6,
}
TOP_LEVEL = {
    "errors": "base", "settings": "base", "threads": "base", "transforms": "base",
    "io": "io",
    "ctc": "stages", "recon": "stages", "registration": "stages", "render": "stages",
    "phantom": "stages", "calib": "stages",
    "scoring": "scoring", "run": "run", "viewer": "viewer",
    "cli": "cli", "__main__": "cli", "__init__": "base",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _imports(path: Path, modules: dict[str, Path], me: str | None = None) -> set[str]:
    """The colonmatch modules ``path`` (module ``me``) imports (``from a.b import c`` is
    ``a.b.c`` when that is a module, else ``a.b``)."""
    me = me or _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("colonmatch"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1]
                                + ([base] if base else []))
            if not base.startswith("colonmatch"):
                continue
            for a in node.names:
                found.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
    return {m for m in found if m in modules and m != me}


def _layer(module: str) -> int:
    parts = module.split(".")
    top = parts[1] if len(parts) > 1 else "__init__"
    assert top in TOP_LEVEL, f"{module}: no layer assigned (add it to TOP_LEVEL and docs/design.md)"
    return LAYERS[TOP_LEVEL[top]]


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(p, modules) for m, p in modules.items()}


def _upward(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"{a} ({_layer(a)}) -> {b} ({_layer(b)})"
                  for a, targets in graph.items() for b in targets if _layer(b) > _layer(a))


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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
                circles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return circles


def test_no_import_goes_up_a_layer():
    up = _upward(_graph())
    assert not up, "imports that run up a layer:\n" + "\n".join(up)


def test_no_import_circle():
    circles = _circles(_graph())
    assert not circles, "import circles: " + "; ".join(" <-> ".join(c) for c in circles)


def test_the_checks_see_a_lazy_upward_import_and_a_circle(tmp_path):
    """The two checks above can fail: a lazy import inside a function of an io module that
    reaches the viewer is found, and so is a two-module loop."""
    src = tmp_path / "fake.py"
    src.write_text("def f():\n    from colonmatch.viewer.app import serve\n", encoding="utf-8")
    targets = _imports(src, _modules(), me="colonmatch.io.fake")
    assert targets == {"colonmatch.viewer.app"}
    assert _upward({"colonmatch.io.fake": targets})
    assert _circles({"colonmatch.io.a": {"colonmatch.io.b"}, "colonmatch.io.b": {"colonmatch.io.a"}})
