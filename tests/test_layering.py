"""The layering of the package, checked on every import statement (module-level and lazy ones alike).

metrics/ and dpvo_bridge/ are leaves (arrays in, arrays out; the declared shared leaf utilities are the only
crossing), loaders/ import only the schema, frames and errors, the UNIVERSE plugin only the public plugin API,
families sit above the leaves and below the runner, and nothing but the CLI imports the CLI. The leaves'
import graph has no cycle. Every package folder ships in the wheel.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: source folder -> the import name it installs as
FOLDERS = {"vatools": "vatools", "metrics": "vatools.metrics", "loaders": "vatools.loaders",
           "dpvo_bridge": "vatools.dpvo_bridge"}
#: leaf utilities of vatools.metrics that dpvo_bridge may use (the shared exact sums, errors and protocol files)
SHARED_LEAF_UTILITIES = ("vatools.metrics.exact_sum", "vatools.metrics.errors", "vatools.metrics.protocols")
PLUGIN_API = ("vatools.schema", "vatools.registry", "vatools.errors")
#: importing module prefix -> the vatools modules it may import (prefixes)
ALLOWED = {
    "vatools.metrics": ("vatools.metrics",),
    "vatools.dpvo_bridge": ("vatools.dpvo_bridge", *SHARED_LEAF_UTILITIES),
    "vatools.loaders": ("vatools.loaders", "vatools.schema", "vatools.frames", "vatools.errors"),
    "vatools.plugins.universe": ("vatools.plugins.universe", *PLUGIN_API),
}
#: importing module prefix -> vatools modules it must not import
FORBIDDEN = {
    "vatools.families": ("vatools.cli", "vatools.runner", "vatools.run_dir", "vatools.demo"),
    "vatools.runner": ("vatools.cli", "vatools.demo"),
    "vatools": ("vatools.cli",),
}


def module_files() -> dict[str, Path]:
    out = {}
    for folder, package in FOLDERS.items():
        for path in (REPO / folder).rglob("*.py"):
            rel = path.relative_to(REPO / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([package, *parts])] = path
    return out


MODULES = module_files()


def _is_package(name: str) -> bool:
    return MODULES.get(name, Path()).name == "__init__.py"


def imports_of(name: str, path: Path) -> set[str]:
    """Absolute vatools module names imported anywhere in ``path`` (relative imports resolved)."""
    package = name if _is_package(name) else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            for alias in node.names:
                candidate = f"{module}.{alias.name}"
                found.add(candidate if candidate in MODULES else module)
    return {m for m in found if m == "vatools" or m.startswith("vatools.")}


GRAPH = {name: imports_of(name, path) for name, path in MODULES.items()}


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def test_the_graph_is_not_empty():
    # a guard against the checks below passing vacuously
    assert len(GRAPH) > 60 and "vatools.metrics.pdms.scene" in GRAPH
    assert "vatools.metrics.exact_sum" in GRAPH["vatools.metrics.planning"]


@pytest.mark.parametrize("prefix", sorted(ALLOWED))
def test_leaves_and_plugins_import_only_what_they_may(prefix):
    bad = []
    for name, targets in GRAPH.items():
        if not _under(name, prefix):
            continue
        for t in targets:
            # importing a parent package (e.g. vatools.metrics for a submodule) is part of importing the leaf
            if any(_under(t, allowed) for allowed in ALLOWED[prefix]) or _under(prefix, t):
                continue
            bad.append(f"{name} imports {t}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("prefix", sorted(FORBIDDEN))
def test_upper_layers_stay_below_what_uses_them(prefix):
    allowed_self = {"vatools": ("vatools.cli", "vatools.__main__")}.get(prefix, ())
    bad = [f"{name} imports {t}" for name, targets in GRAPH.items()
           if _under(name, prefix) and not any(_under(name, s) for s in allowed_self)
           for t in targets for f in FORBIDDEN[prefix] if _under(t, f)]
    assert not bad, "\n".join(bad)


def test_leaf_imports_form_a_dag():
    leaves = {n for n in GRAPH if any(_under(n, p) for p in ("vatools.metrics", "vatools.dpvo_bridge",
                                                             "vatools.loaders"))}
    edges = {n: {t for t in GRAPH[n] if t in leaves and not _under(n, t)} for n in leaves}
    state: dict[str, int] = {}

    def visit(n, path):
        state[n] = 1
        for t in edges[n]:
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join([*path, n, t]))
            if t not in state:
                visit(t, [*path, n])
        state[n] = 2

    for n in sorted(leaves):
        if n not in state:
            visit(n, [])


def test_a_cycle_would_be_found():
    # the same walk on a two-module cycle must fail (so the check above can fail)
    global GRAPH
    saved = GRAPH
    try:
        GRAPH = {**saved, "vatools.metrics.a": {"vatools.metrics.b"}, "vatools.metrics.b": {"vatools.metrics.a"}}
        with pytest.raises(AssertionError, match="import cycle"):
            test_leaf_imports_form_a_dag()
    finally:
        GRAPH = saved


def test_every_package_folder_ships_in_the_wheel(tmp_path):
    import shutil

    src = tmp_path / "src"
    src.mkdir()
    for item in ("pyproject.toml", "README.md", "LICENSE", *FOLDERS):
        (shutil.copytree if (REPO / item).is_dir() else shutil.copy)(
            REPO / item, src / item, **({"ignore": shutil.ignore_patterns("__pycache__")}
                                        if (REPO / item).is_dir() else {}))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(tmp_path / "dist"), str(src)], check=True, capture_output=True)
    wheel = next((tmp_path / "dist").glob("vatools-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {name.replace(".", "/") + ("/__init__.py" if path.name == "__init__.py" else ".py")
               for name, path in MODULES.items()}
    missing = sorted(shipped - names)
    assert not missing, f"modules missing from the wheel: {missing}"
    data = [p for p in (REPO / "metrics" / "protocols").rglob("*.json")]
    missing_data = sorted(str(p) for p in data
                          if f"vatools/metrics/{p.relative_to(REPO / 'metrics').as_posix()}" not in names)
    assert data and not missing_data, f"protocol files missing from the wheel: {missing_data}"
    licence = [n for n in names if n.endswith(".dist-info/licenses/LICENSE")]
    assert licence and "Apache License" in zipfile.ZipFile(wheel).read(licence[0]).decode()
