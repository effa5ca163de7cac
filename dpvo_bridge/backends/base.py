"""The visual-odometry interface shared by every backend.

``estimate(frames, K)`` takes ``N`` frames (``uint8 (H, W, 3)`` RGB or ``(H, W)`` grey, or one
``(N, H, W[, 3])`` array) and the ``(3, 3)`` intrinsics, and returns camera-to-world poses ``(N, 4, 4)`` in
OpenCV camera axes with the world = the first camera, in arbitrary (monocular) scale. Failures are
results, not exceptions: ``ok`` is False with a ``reason``, so a batch evaluation goes on.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


class VOUnavailable(RuntimeError):
    """A backend cannot run here (missing package, no CUDA); the message says what to install."""


@dataclass
class VOResult:
    """The camera track a backend estimated, whether every step succeeded and why not."""
    T_wc: np.ndarray                   # (N, 4, 4) camera-to-world, world = first camera
    ok: bool                           # every step estimated
    reason: str | None = None          # why not: "no_motion", "too_few_matches", ...
    step_ok: np.ndarray | None = None  # (N-1,) per step
    method: str = ""
    diagnostics: dict = field(default_factory=dict)


@runtime_checkable
class VisualOdometry(Protocol):
    """The interface of a visual-odometry backend (see the module docstring)."""
    name: str

    def estimate(self, frames: Sequence[np.ndarray], K: np.ndarray, *, clip_id: str | None = None) -> VOResult:
        """Camera-to-world poses of ``frames`` (world = first camera) with intrinsics ``K``."""
