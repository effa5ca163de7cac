"""The embedded synthetic driving world: kinematics (``world``), samples (``samples``) and its loader."""

from .samples import default_camera, scene_samples
from .world import SCENARIO_WEIGHTS, Scene, make_scene, split_of

__all__ = ["SCENARIO_WEIGHTS", "Scene", "default_camera", "make_scene", "scene_samples", "split_of"]
