"""The package as users get it: every module in the wheel, the layers importing one way, a light CLI."""

import ast
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOP_LEVEL = ("study", "fmu", "cli")
#: the layers of study/, lowest first: a module may import its own layer and those below it
STUDY_LAYERS = ("systems", "model", "definitions", "control", "run", "output", "sweep", "report")


def _modules() -> dict[str, Path]:
    out = {}
    for top in TOP_LEVEL:
        for path in sorted((ROOT / top).rglob("*.py")):
            name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = path
    return out


def _imports(name: str, path: Path) -> set[str]:
    """Every pm3rrr module ``name`` imports, at the top or inside a function (relative ones resolved)."""
    tree = ast.parse(path.read_text())
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            elif node.module is not None and node.module.startswith("pm3rrr."):
                target = node.module[len("pm3rrr.") :]
            else:
                continue
            found.add(target)
            found.update(f"{target}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            found.update(a.name[len("pm3rrr.") :] for a in node.names if a.name.startswith("pm3rrr."))
    return found & set(_modules())


def _layer(module: str) -> tuple[str, int]:
    parts = module.split(".")
    if parts[0] == "study" and len(parts) > 1 and parts[1] in STUDY_LAYERS:
        return "study", STUDY_LAYERS.index(parts[1])
    return parts[0], -1


def test_imports_go_one_way_with_no_circles():
    """systems <- model <- spec <- control <- run <- output <- sweep <- report <- cli; fmu uses study
    but study never fmu or cli; no two modules import each other, not even inside a function."""
    modules = _modules()
    graph = {name: _imports(name, path) for name, path in modules.items()}
    for name, targets in graph.items():
        top, level = _layer(name)
        for target in targets:
            t_top, t_level = _layer(target)
            if top == "study":
                assert t_top == "study", f"{name} imports {target}: study/ may not import fmu/ or cli/"
                assert t_level <= level, f"{name} ({STUDY_LAYERS[level]}) imports {target} from a higher layer"
            elif top == "fmu":
                assert t_top != "cli", f"{name} imports the command line {target}"
    seen, stack = set(), set()

    def visit(node, path):
        if node in stack:
            raise AssertionError(f"an import circle: {' -> '.join(path + [node])}")
        if node in seen:
            return
        stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt in graph and nxt != node and not modules[nxt].name == "__init__.py":
                visit(nxt, path + [node])
        stack.discard(node)
        seen.add(node)

    for name in graph:
        visit(name, [])


def _heavy_imports(args: list[str]) -> list[str]:
    script = (
        "import sys\nfrom pm3rrr.cli.main import app\ntry:\n    app(sys.argv[1:], standalone_mode=False)\n"
        "except SystemExit:\n    pass\nprint('LOADED:' + ','.join(m for m in ('casadi', 'fmpy', 'scipy', 'matplotlib', "
        "'dask') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    loaded = out.stdout.rsplit("LOADED:", 1)[1].strip()
    return [m for m in loaded.split(",") if m]


@pytest.mark.parametrize("args", [["--help"], ["schema"], ["run", "--help"], ["fmu", "check", "--help"]])
def test_help_and_schema_load_no_model_and_no_fmu_library(args):
    assert _heavy_imports(args) == []


@pytest.mark.slow
def test_the_built_wheel_holds_every_module(tmp_path):
    """pip builds the wheel from pyproject.toml and setup.py: every .py of study/, fmu/, cli/ is in it
    as pm3rrr/<path>, and the FMU glue's and the integrator's C files as package data."""
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(ROOT)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("pm3rrr-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in _modules().values():
        assert f"pm3rrr/{path.relative_to(ROOT).as_posix()}" in names, path
    assert {"pm3rrr/fmu/c/fmi2_glue.c", "pm3rrr/fmu/c/radau5.c", "pm3rrr/fmu/c/radau5.h"} <= names
    assert {"pm3rrr/study/systems/c/ivp.c", "pm3rrr/study/systems/c/ivp.h"} <= names  # the compiled integrator


def test_the_cache_key_covers_the_model_code_at_any_depth_and_nothing_above_it(tmp_path):
    """The function cache's source hash reads every module of the layers the cached functions are built
    from, nested folders included (a file added below them changes the key), and no report or sweep code."""
    from pm3rrr.study.systems.cache import MODEL_PACKAGES, model_sources

    read = {p.relative_to(ROOT / "study").as_posix() for p in model_sources()}
    assert {"systems/system.py", "model/plant.py", "definitions/study.py", "control/controller.py"} <= read
    for path in _modules().values():
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("study/") and path.name != "__init__.py":
            assert (rel.split("/")[1] in MODEL_PACKAGES) == (rel[len("study/") :] in read), rel
    nested = tmp_path / "study" / "model" / "deeper" / "more.py"
    nested.parent.mkdir(parents=True)
    nested.write_text("X = 1\n")
    assert nested in model_sources(tmp_path / "study")
