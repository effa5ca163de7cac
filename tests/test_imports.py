"""Import costs and package layout: metric leaves must stay light and namespaced."""

import subprocess
import sys

import pytest


def imported_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return set(out.split())


@pytest.mark.parametrize("module", ["vatools.metrics.planning", "vatools.metrics"])
def test_planning_metrics_import_no_heavy_dependencies(module):
    mods = imported_after(f"import {module}")
    assert module in mods
    for heavy in ("torch", "cv2", "matplotlib"):
        assert heavy not in mods, f"importing {module} imported {heavy}"


def test_the_leaves_export_their_main_functions_lazily():
    # importing one export loads only its module: planning does not pull PDMS, FID or the alignment code
    mods = imported_after("from vatools.metrics import open_loop_metrics")
    assert "vatools.metrics.planning" in mods
    assert not {"vatools.metrics.pdms", "vatools.metrics.frechet", "vatools.dpvo_bridge"} & mods
    mods = imported_after("from vatools.dpvo_bridge import umeyama")
    assert "vatools.dpvo_bridge.align" in mods and "vatools.dpvo_bridge.consistency" not in mods
    import vatools.dpvo_bridge as bridge
    import vatools.metrics as metrics
    from vatools.dpvo_bridge.align import umeyama
    from vatools.metrics.planning import open_loop_metrics

    assert metrics.open_loop_metrics is open_loop_metrics and bridge.umeyama is umeyama
    assert metrics.pdms.score_scene is not None and "kid" in dir(metrics)
    for package in (metrics, bridge):
        for name in package.__all__:
            assert getattr(package, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = metrics.nope


def test_namespaced_packages_only():
    mods = imported_after("import vatools.metrics, vatools.loaders, vatools.dpvo_bridge")
    assert {"vatools.metrics", "vatools.loaders", "vatools.dpvo_bridge"} <= mods
    for name in ("metrics", "loaders", "dpvo_bridge"):
        r = subprocess.run([sys.executable, "-c", f"import {name}"], capture_output=True, text=True, cwd="/")
        assert r.returncode != 0 and "ModuleNotFoundError" in r.stderr


def test_python_dash_m():
    r = subprocess.run([sys.executable, "-m", "vatools", "--version"], capture_output=True, text=True, check=True)
    assert r.stdout.startswith("vatools ")


def test_the_version_has_one_source():
    from importlib import metadata

    import vatools

    # pyproject.toml reads the version from vatools.__version__ (dynamic), so the two cannot drift apart
    assert metadata.version("vatools") == vatools.__version__
    r = subprocess.run([sys.executable, "-m", "vatools", "--version"], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == f"vatools {vatools.__version__}"
