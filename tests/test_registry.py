import subprocess
import sys
import textwrap

import numpy as np
import pytest

from vatools import registry
from vatools.errors import RegistryError


def test_builtins_come_from_vatools_entry_points():
    infos = {i.name: i for i in registry.models.info()}
    assert infos["constant_velocity"].distribution == "vatools"
    assert infos["ground_truth"].target == "vatools.baselines:GroundTruthModel"
    assert "synthetic" in registry.loaders.names()


def test_did_you_mean():
    with pytest.raises(RegistryError, match="Did you mean 'constant_velocity'"):
        registry.create_model("constant_velocty")


@pytest.fixture
def fake_distribution(tmp_path, monkeypatch):
    """A third-party plugin installed as a plain dist-info folder on sys.path."""
    (tmp_path / "fake_wam.py").write_text(textwrap.dedent("""
        import numpy as np
        from vatools.schema import Prediction

        class StandStill:
            name = "stand_still"
            modes = ("trajectory",)
            def __init__(self, horizon=8):
                self.horizon = horizon
            def predict(self, samples, mode="trajectory"):
                return [Prediction(token=s.token, trajectory=np.zeros((self.horizon, 3))) for s in samples]
    """))
    info = tmp_path / "fake_wam-1.2.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-wam\nVersion: 1.2\n")
    (info / "entry_points.txt").write_text("[vatools.models]\nstand_still = fake_wam:StandStill\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.models.refresh()
    yield tmp_path
    monkeypatch.undo()
    sys.modules.pop("fake_wam", None)
    registry.models.refresh()


def test_third_party_plugin_is_discovered(fake_distribution, synthetic_samples):
    infos = {i.name: i for i in registry.models.info()}
    assert infos["stand_still"].distribution == "fake-wam" and infos["stand_still"].version == "1.2"
    model = registry.create_model("stand_still", horizon=8)
    preds = model.predict(synthetic_samples[:3])
    assert [p.token for p in preds] == [s.token for s in synthetic_samples[:3]]
    assert np.all(preds[0].trajectory == 0)


def test_in_process_registration():
    class Dummy:
        name, modes = "dummy", ("trajectory",)

        def predict(self, samples, mode="trajectory"):
            return []

    registry.models.register("dummy", Dummy)
    try:
        assert isinstance(registry.create_model("dummy"), registry.WorldActionModel)
    finally:
        registry.models.unregister("dummy")
    assert "dummy" not in registry.models


def test_not_a_model_is_rejected():
    registry.models.register("broken", lambda: object())
    try:
        with pytest.raises(RegistryError, match="has no 'name'"):
            registry.create_model("broken")
    finally:
        registry.models.unregister("broken")


def test_vatools_ls_cli():
    out = subprocess.run([sys.executable, "-m", "vatools", "ls"], capture_output=True, text=True, check=True).stdout
    lines = [ln for ln in out.splitlines() if "constant_velocity" in ln]
    assert lines and "vatools" in lines[0] and "0.1.0" in lines[0]
