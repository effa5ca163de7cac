"""Flow matching in the paper's convention, and the boundary to Wan's.

Paper: ``p`` is the data fraction, ``Y_p = (1 - p) eps + p Y0``, the network predicts ``v = Y0 - eps`` and
an Euler step is ``Y <- Y + (p_next - p) v``; blocks are conditioned on ``t = 1000 (1 - p)``.
Wan / DiffSynth: ``sigma = 1 - p``, ``x = (1 - sigma) x0 + sigma eps`` and the target is ``eps - x0``, so a
Wan-pretrained backbone predicts ``u = -v`` at ``t = 1000 sigma``: :func:`from_wan_velocity` converts.
Time grid: DiffSynth's shifted sigmas ``shift s / (1 + (shift - 1) s)`` on ``s = linspace(1, 0, K + 1)``.
"""

from __future__ import annotations

import torch


def noisy(y0: torch.Tensor, eps: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """The point ``(1 - p) eps + p y0`` at flow time ``p`` (0 = noise, 1 = data)."""
    p = p.reshape(-1, *([1] * (y0.dim() - 1)))
    return (1 - p) * eps + p * y0


def target(y0: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """The velocity target ``v = y0 - eps`` (the paper's convention)."""
    return y0 - eps


def wan_timestep(p: torch.Tensor) -> torch.Tensor:
    """Wan's timestep ``1000 (1 - p)`` of flow time ``p``."""
    return 1000.0 * (1.0 - p)


def from_wan_velocity(u: torch.Tensor) -> torch.Tensor:
    """Wan's prediction ``eps - x0`` as the paper's ``v = Y0 - eps``."""
    return -u


def shifted_sigma(s: torch.Tensor, shift: float) -> torch.Tensor:
    """Noise level ``s`` after the sampler's ``shift`` (``shift s / (1 + (shift - 1) s)``)."""
    return shift * s / (1 + (shift - 1) * s)


def p_grid(steps: int, shift: float) -> torch.Tensor:
    """``steps + 1`` flow times from 0 (noise) to 1 (data)."""
    s = torch.linspace(1.0, 0.0, steps + 1, dtype=torch.float64)
    return (1.0 - shifted_sigma(s, shift)).float()


def sample_p(n: int, shift: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """Training flow times: uniform on the shifted grid (more mass at high noise, as the release)."""
    return 1.0 - shifted_sigma(torch.rand(n, generator=generator), shift)


def euler_step(y: torch.Tensor, v: torch.Tensor, p: float, p_next: float) -> torch.Tensor:
    """One Euler step of ``y`` from flow time ``p`` to ``p_next`` along velocity ``v``."""
    return y + (p_next - p) * v


def release_loss_weight(p: torch.Tensor, shift: float, grid_steps: int = 1000) -> torch.Tensor:
    """The UNIVERSE release's per-sample loss weight (DiffSynth ``FlowMatchScheduler.training_weight``).

    On its training grid (``grid_steps`` shifted sigmas from 1 to 0.003 / 1.002, timesteps ``1000 sigma``) the
    weight is ``exp(-2 ((t - N/2) / N)^2)`` with ``N = grid_steps``, minus its minimum, scaled to mean 1; a
    flow time ``p`` takes the weight of the nearest grid timestep, as the release's ``argmin`` lookup does.
    """
    sigma_min = 0.003 / 1.002
    sigmas = shifted_sigma(torch.linspace(1.0, sigma_min, grid_steps, dtype=torch.float64), shift)
    t_grid = 1000.0 * sigmas
    y = torch.exp(-2 * ((t_grid - grid_steps / 2) / grid_steps) ** 2)
    y = y - y.min()
    weights = y * (grid_steps / y.sum())
    t = 1000.0 * (1.0 - p.double().cpu())
    nearest = (t_grid[None, :] - t[:, None]).abs().argmin(1)
    return weights[nearest].float()
