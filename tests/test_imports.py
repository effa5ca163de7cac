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


BLOCK_EXTRAS = '''
import importlib.abc, sys
class NoExtras(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"torch", "safetensors", "matplotlib", "ray", "trimesh", "open3d", "diffusers",
                                  "transformers", "accelerate"}:
            raise ImportError(f"{name} is blocked: this run has no extras")
sys.meta_path.insert(0, NoExtras())
'''


def test_the_base_install_scores_planning_pdms_and_alignment():
    # no extras (torch, matplotlib, ...): open-loop metrics, PDMS and Umeyama still import and run
    code = BLOCK_EXTRAS + '''
import numpy as np
from vatools.metrics import open_loop_metrics, pdms
from vatools.dpvo_bridge import umeyama
from vatools.synthetic.pdms_scenes import pdm_scenes
from vatools.synthetic.samples import scene_samples
from vatools.synthetic.world import make_scene

gt = np.cumsum(np.full((2, 6, 2), [2.0, 0.0]), axis=1)
none = {"xy": np.zeros((2, 0, 7, 2)), "yaw": np.zeros((2, 0, 7)), "size": np.zeros((2, 0, 2)),
        "category": np.zeros((2, 0), object), "valid": np.zeros((2, 0, 7), bool)}
assert abs(open_loop_metrics(gt + 0.3, gt, None, none).summary["l2_at_3s"] - 0.3 * 2 ** 0.5) < 1e-9
world = make_scene(0, 0)
samples = {s.token: s for s in scene_samples(world)}
token, scene = next(iter(pdm_scenes(world).items()))
assert 0.0 <= pdms.score_scene(scene, samples[token].trajectory).score <= 1.0
assert abs(float(umeyama(gt[0], 2 * gt[0]).s) - 2.0) < 1e-12
print("ok")
'''
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_importing_pdms_and_umeyama_stays_light():
    # `import vatools.metrics` plus PDMS and Umeyama: about 0.15 s; scipy.signal (0.8 s, used only by the
    # comfort filter when a scene is scored) and torch are not imported
    mods = imported_after("from vatools.metrics import open_loop_metrics, pdms; "
                          "from vatools.dpvo_bridge import umeyama")
    assert "vatools.metrics.pdms.batch" in mods and "vatools.dpvo_bridge.align" in mods
    assert not {"scipy.signal", "scipy.stats", "torch", "matplotlib"} & mods
