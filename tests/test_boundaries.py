"""Module boundaries the brief sets: layers import downwards only, one module imports bpy,
estimation runs without it, no import cycles, no module or function grown too long."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "rgb2cad"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports() -> dict[str, set[str]]:
    """module -> the rgb2cad modules it imports anywhere in its text (lazy imports too);
    `from a.b import c` counts as a.b.c where that is a module, else as a.b."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.startswith("rgb2cad")}
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("rgb2cad"):
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    found.add(sub if sub in modules else node.module)
        graph[name] = {m for m in found if m in modules and m != name}
    return graph


def _layer_violations(graph, layer: str, forbidden: tuple[str, ...]) -> list[str]:
    return sorted(f"{m} -> {d}" for m, deps in graph.items() if m.startswith(layer)
                  for d in deps if d.startswith(forbidden))


def test_layers_import_downwards_only():
    graph = _imports()
    # geometry and the image, process and error helpers beside it import nothing else of
    # rgb2cad.
    leaf = [f"{m} -> {d}" for m, deps in graph.items()
            if m.startswith("rgb2cad.geometry")
            or m in ("rgb2cad.images", "rgb2cad.processes", "rgb2cad.errors")
            for d in deps if not d.startswith("rgb2cad.geometry")]
    assert leaf == []
    # cache holds the formats only: arrays in, arrays out, nothing computed on them.
    formats = [f"{m} -> {d}" for m, deps in graph.items() if m.startswith("rgb2cad.cache")
               for d in deps if not d.startswith("rgb2cad.cache")]
    assert formats == []
    assert _layer_violations(graph, "rgb2cad.model", (
        "rgb2cad.pipeline", "rgb2cad.cli", "rgb2cad.worker")) == []
    assert _layer_violations(graph, "rgb2cad.pipeline", ("rgb2cad.cli",)) == []


def test_no_import_cycles():
    graph = _imports()
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles = []

    def visit(module, path):
        state[module] = 1
        for dep in sorted(graph[module]):
            if state.get(dep) == 1:
                cycles.append(" -> ".join(path[path.index(dep):] + [dep]))
            elif dep not in state:
                visit(dep, path + [dep])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert cycles == []


def test_the_estimation_path_never_reaches_the_worker_module():
    graph = _imports()
    seen, todo = set(), ["rgb2cad.pipeline.estimate", "rgb2cad.pipeline.evaluate"]
    while todo:
        module = todo.pop()
        if module not in seen:
            seen.add(module)
            todo += graph[module]
    assert "rgb2cad.worker.blender" not in seen
    assert not any(m.startswith("rgb2cad.pipeline.render") for m in seen)


def test_only_the_blender_worker_imports_bpy():
    importers = sorted(p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
                       if "import bpy" in p.read_text())
    assert importers == ["worker/blender.py"]


def test_estimation_and_evaluation_do_not_load_blender():
    code = ("import sys\n"
            "import rgb2cad.cli, rgb2cad.pipeline.estimate, rgb2cad.pipeline.evaluate\n"
            "import rgb2cad.pipeline.export, rgb2cad.worker.blender\n"
            "assert 'bpy' not in sys.modules, 'bpy was imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_modules_and_functions_stay_short():
    """The CLI under 250 lines, every module at most 400, every function at most 80."""
    assert len((PACKAGE / "cli.py").read_text().splitlines()) < 250
    long_modules, long_functions = [], []
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        if len(text.splitlines()) > 400:
            long_modules.append(path.name)
        for node in ast.walk(ast.parse(text)):
            if (isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                    and node.end_lineno - node.lineno + 1 > 80):
                long_functions.append(f"{path.name}:{node.name}")
    assert long_modules == [] and long_functions == []
