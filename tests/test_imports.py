"""How the add-on's modules depend on each other: the engine imports without Blender, and no
module imports one that imports it back (data flows one way: Blender -> core -> gpu)."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "addon"


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set) -> set:
    """The addon modules a file imports, at any level (inside functions too)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in modules}
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            base = base[: len(base) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else []))
            # "from . import x" names a module x; "from .m import y" the module m.
            named = {f"{target}.{a.name}" for a in node.names} & modules
            out |= named or ({target} & modules)
    return out - {name}


def _graph() -> dict:
    files = [p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts]
    modules = {_module_name(p) for p in files}
    return {_module_name(p): _imports(p, modules) for p in files}


def _cycles(graph: dict) -> list:
    """Strongly connected components of more than one module (Tarjan)."""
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
            part = []
            while True:
                w = stack.pop()
                on.discard(w)
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                out.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    graph = _graph()
    assert "addon.blender.gpu.renderer" in graph and graph["addon.core.projection"]  # the walk sees the modules
    assert _cycles(graph) == []


def test_the_walk_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_engine_needs_no_blender():
    """Every module of addon.core imports with bpy, gpu and mathutils unavailable."""
    modules = sorted(m for m in _graph() if m.startswith("addon.core"))
    script = ("import sys, importlib\n"
              "for name in ('bpy', 'gpu', 'mathutils', 'gpu_extras'):\n"
              "    sys.modules[name] = None\n"
              f"for m in {modules!r}:\n"
              "    importlib.import_module(m)\n"
              "import addon.cli\n"
              "print('CORE-OK')\n")
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert "CORE-OK" in run.stdout, run.stderr[-2000:]
    assert len(modules) > 15
