"""``SyntheticLoader``: the embedded synthetic benchmark as a dataset (registered as loader ``synthetic``).

The benchmark is rendered once into vatools' folder format (under ``$VATOOLS_HOME/synthetic/`` unless a
``root`` is given) and read back with :class:`vatools.loaders.folder.FolderLoader`, so the samples a model
sees here are exactly those any other tool would read from the files.
"""

from __future__ import annotations

from functools import lru_cache

from ..errors import ConfigError
from ..loaders.folder import FolderLoader
from .benchmark import ensure_benchmark
from .pdms_scenes import pdm_scenes
from .world import SPLITS, make_scene


class SyntheticLoader(FolderLoader):
    """Samples of ``scenes`` procedurally generated scenes of world ``seed``.

    Args:
        scenes: number of scenes (scene indices 0 .. scenes-1).
        seed: world seed; the same seed gives identical samples and byte-identical files.
        split: ``"train"``, ``"val"``, ``"test"`` or None for all scenes.
        root: where the rendered dataset lives (generated there if absent); default: the cache.
        fps: frame rate of the stored frames, 2 (the benchmark) or 10 (video rate).
        on_error, verify: as :class:`~vatools.loaders.folder.FolderLoader`.
    """

    name = "synthetic"
    splits = SPLITS

    def __init__(self, scenes: int = 64, seed: int = 0, split: str | None = None, root=None, fps: int = 2,
                 image_format: str = "jpg", on_error: str = "raise", verify: str = "header"):
        split = None if split == "all" else split
        if split is not None and split not in SPLITS:
            raise ConfigError(f"unknown split {split!r} of the synthetic benchmark; expected one of {SPLITS}")
        self.num_scenes = int(scenes)
        self.seed = int(seed)
        path = ensure_benchmark(scenes=self.num_scenes, seed=self.seed, fps=fps, image_format=image_format, root=root)
        super().__init__(path, split=split, on_error=on_error, verify=verify)

    def pdm_scene(self, token: str):
        """The PDMS inputs of ``token`` (a :class:`~vatools.metrics.pdms.PDMScene`), or None.

        None when its anchor has less than the 5 s of future NAVSIM's scenes have.
        """
        scene_name = token.rsplit("-k", 1)[0]
        index = int(scene_name.rsplit("-", 1)[1])
        return _scene_pdm(self.seed, index).get(token)


@lru_cache(maxsize=256)
def _scene_pdm(seed: int, index: int) -> dict:
    return pdm_scenes(make_scene(seed, index))
