"""DPVO (princeton-vl/DPVO) as a subprocess: CUDA only, imported or run lazily, never required.

DPVO's demo reads a folder of images and a one-line calibration file ``fx fy cx cy``, and with
``--save_trajectory`` writes ``saved_trajectories/<name>.txt`` in TUM format (camera-to-world, world =
first camera, OpenCV axes, arbitrary scale). DPVO initialises only after 8 accepted frames and drops
frames with little flow before that, so clips shorter than 8 moving frames fail; the result says so.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

import numpy as np

from ..trajectory_io import read_tum
from .base import VOResult, VOUnavailable


def calibration_line(K) -> str:
    """DPVO's calibration file content for pinhole intrinsics ``K`` (no distortion)."""
    K = np.asarray(K, np.float64)
    return " ".join(repr(float(v)) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])) + "\n"


def write_clip(frames, K, out_dir) -> tuple[Path, Path]:
    """Frames as ``images/000000.png …`` (BGR, as cv2 writes) and ``calib.txt`` under ``out_dir``."""
    import cv2

    out_dir = Path(out_dir)
    images = out_dir / "images"
    images.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        f = np.asarray(f)
        cv2.imwrite(str(images / f"{i:06d}.png"), f[..., ::-1] if f.ndim == 3 else f)
    calib = out_dir / "calib.txt"
    calib.write_text(calibration_line(K))
    return images, calib


def cuda_available() -> bool:
    """Whether a CUDA device is visible to PyTorch (DPVO needs one)."""
    try:
        import torch
    except ImportError:
        return False
    return bool(torch.cuda.is_available())


class DPVOBackend:
    """Runs ``python demo.py`` of a DPVO checkout (``dpvo_root`` or ``$DPVO_ROOT``) on each clip."""

    name = "dpvo"

    def __init__(self, dpvo_root=None, network: str = "dpvo.pth", stride: int = 1, timeout_s: float = 600.0,
                 python: str = sys.executable):
        root = dpvo_root or os.environ.get("DPVO_ROOT")
        self.root = Path(root) if root else None
        self.network = network
        self.stride = stride
        self.timeout_s = timeout_s
        self.python = python

    def check(self) -> None:
        """Raise :class:`VOUnavailable` with the fix when DPVO cannot run here."""
        if not cuda_available():
            raise VOUnavailable("DPVO needs a CUDA GPU and torch with CUDA; none is available here. Use the "
                                "'opencv' backend (CPU) or precomputed trajectories ('files').")
        if self.root is None or not (self.root / "demo.py").exists():
            raise VOUnavailable("DPVO not found: clone and build princeton-vl/DPVO, download its weights, and "
                                "pass dpvo_root=... or set DPVO_ROOT to the checkout (the folder with demo.py)")
        if not (self.root / self.network).exists():
            raise VOUnavailable(f"DPVO weights {self.root / self.network} not found (see DPVO's README)")

    def estimate(self, frames, K, *, clip_id: str | None = None) -> VOResult:
        """Run DPVO on ``frames`` in a subprocess and read back its camera track."""
        self.check()
        root = self.root
        assert root is not None  # check() refused a missing checkout
        name = clip_id or uuid.uuid4().hex
        with tempfile.TemporaryDirectory(prefix="vatools-dpvo-") as tmp:
            images, calib = write_clip(frames, K, tmp)
            cmd = [self.python, "demo.py", "--imagedir", str(images), "--calib", str(calib), "--stride",
                   str(self.stride), "--network", self.network, "--name", name, "--save_trajectory"]
            try:
                proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                return VOResult(np.tile(np.eye(4), (len(frames), 1, 1)), False, "timeout", method="dpvo")
            out = root / "saved_trajectories" / f"{name}.txt"
            if proc.returncode != 0 or not out.exists():
                tail = (proc.stderr or proc.stdout)[-500:]
                return VOResult(np.tile(np.eye(4), (len(frames), 1, 1)), False, f"dpvo_failed: {tail}", method="dpvo")
            _, T = read_tum(out)
            shutil.move(str(out), str(Path(tmp) / out.name))
        ok = len(T) == len(frames)
        return VOResult(np.linalg.inv(T[0]) @ T, ok, None if ok else "frames_dropped", method="dpvo",
                        diagnostics={"returned_poses": len(T)})
