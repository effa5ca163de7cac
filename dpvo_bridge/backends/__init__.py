"""Visual-odometry backends: ``opencv`` (CPU, always available), ``dpvo`` (CUDA, optional), ``files``."""

from .base import VOResult, VOUnavailable, VisualOdometry, get_backend

__all__ = ["VOResult", "VOUnavailable", "VisualOdometry", "get_backend"]
