"""``SyntheticLoader``: the embedded synthetic benchmark as a dataset (registered as loader ``synthetic``)."""

from __future__ import annotations

from functools import cached_property

from ..loaders.base import SampleIndex
from .samples import scene_samples
from .world import SPLITS, make_scene, split_of


class SyntheticLoader(SampleIndex):
    """Samples of ``scenes`` procedurally generated scenes of world ``seed``.

    Args:
        scenes: number of scenes (scene indices 0 .. scenes-1).
        seed: world seed; the same seed gives identical samples.
        split: ``"train"``, ``"val"``, ``"test"`` or None for all scenes.
        root: ignored (accepted so every loader takes the same keywords).
    """

    name = "synthetic"
    splits = SPLITS

    def __init__(self, scenes: int = 64, seed: int = 0, split: str | None = None, root=None, on_error="raise"):
        if split is not None and split not in SPLITS:
            raise ValueError(f"unknown split {split!r} of the synthetic benchmark; expected one of {SPLITS}")
        self.num_scenes = int(scenes)
        self.seed = int(seed)
        self.split = split
        self.on_error = on_error

    @cached_property
    def _samples(self):
        out = {}
        for i in range(self.num_scenes):
            if self.split is None or split_of(i) == self.split:
                for s in scene_samples(make_scene(self.seed, i)):
                    out[s.token] = s
        return out

    def _all_tokens(self) -> list[str]:
        return list(self._samples)

    def _load(self, token: str):
        return self._samples[token]
