"""Built-in latent codec and toy text encoder (the protocols the ``wan22`` backend also implements).

``LatentCodec.encode(frames uint8 (B, T, H, W, 3), latent_frames) -> (B, C, F, h, w)`` normalised latents and
``decode(latents, size) -> uint8 (B, F, H, W, 3)``. ``TextEncoder.encode(list[str]) -> (B, text_len, text_dim)``
zero-padded, no key mask (as Wan pads umT5 outputs to 512).

:class:`PatchPCACodec` is deterministic: frames are resized to ``image_hw``, scaled to [-1, 1], cut into
16 x 16 cells, each cell average-pooled to 4 x 4 x 3 = 48 values and projected on a PCA basis fitted to
training frames (``fit``), then standardised per channel; time is compressed by averaging equal groups of
frames per latent frame. Decoding inverts the projection (a blurry but honest reconstruction) and repeats each
latent frame over its group.
"""

from __future__ import annotations

import re
import zlib

import cv2
import numpy as np
import torch
from torch import nn

CELL, SUB = 16, 4


class PatchPCACodec(nn.Module):
    """Video latents by PCA of 16 x 16 pixel cells (fitted to training frames)."""
    def __init__(self, latent_channels: int, image_hw: tuple[int, int]):
        super().__init__()
        self.channels, self.image_hw = latent_channels, tuple(image_hw)
        dim = SUB * SUB * 3
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("basis", torch.eye(dim)[:, :latent_channels].clone())
        self.register_buffer("scale", torch.ones(latent_channels))

    def _cells(self, frames: np.ndarray) -> torch.Tensor:
        """``(N, H, W, 3)`` uint8 -> ``(N, h, w, 48)`` pooled cell vectors in [-1, 1]."""
        H, W = self.image_hw
        out = []
        for f in frames:
            small = cv2.resize(f, (W // CELL * SUB, H // CELL * SUB), interpolation=cv2.INTER_AREA)
            out.append(small)
        x = torch.from_numpy(np.stack(out)).to(self.mean.device).float() / 127.5 - 1.0   # (N, h*4, w*4, 3)
        N, hh, ww, _ = x.shape
        x = x.reshape(N, hh // SUB, SUB, ww // SUB, SUB, 3).permute(0, 1, 3, 2, 4, 5)
        return x.reshape(N, hh // SUB, ww // SUB, SUB * SUB * 3)

    @torch.no_grad()
    def fit(self, frames: np.ndarray) -> PatchPCACodec:
        """Fit the PCA basis to uint8 frames ``(N, H, W, 3)``; returns ``self``."""
        cells = self._cells(frames).reshape(-1, SUB * SUB * 3).double()
        mean = cells.mean(0)
        u, s, vt = torch.linalg.svd(cells - mean, full_matrices=False)
        basis = vt[:self.channels].T
        # a deterministic sign per component (largest entry positive)
        basis = basis * torch.sign(basis[basis.abs().argmax(0), torch.arange(basis.shape[1])])
        z = (cells - mean) @ basis
        self.mean.copy_(mean.float())
        self.basis.copy_(basis.float())
        self.scale.copy_(z.std(0).clamp_min(1e-6).float())
        return self

    @torch.no_grad()
    def encode(self, clips: np.ndarray, latent_frames: int) -> torch.Tensor:
        """``(B, T, H, W, 3)`` uint8 -> ``(B, C, latent_frames, h, w)``; T must be a multiple of latent_frames."""
        B, T = clips.shape[:2]
        if T % latent_frames:
            raise ValueError(f"{T} frames do not split into {latent_frames} latent frames")
        cells = self._cells(clips.reshape(-1, *clips.shape[2:]))
        z = ((cells - self.mean) @ self.basis) / self.scale                # (B*T, h, w, C)
        z = z.reshape(B, latent_frames, T // latent_frames, *z.shape[1:]).mean(2)
        return z.permute(0, 4, 1, 2, 3).contiguous()

    @torch.no_grad()
    def decode(self, z: torch.Tensor, size: tuple[int, int], frames_per_latent: int) -> np.ndarray:
        """``(B, C, F, h, w)`` -> uint8 ``(B, F * frames_per_latent, H, W, 3)`` at ``size = (W, H)``."""
        B, C, Fr, h, w = z.shape
        cells = (z.permute(0, 2, 3, 4, 1).to(self.mean.device).float() * self.scale) @ self.basis.T + self.mean
        x = cells.reshape(B * Fr, h, w, SUB, SUB, 3).permute(0, 1, 3, 2, 4, 5).reshape(B * Fr, h * SUB, w * SUB, 3)
        img = ((x.clamp(-1, 1) + 1) * 127.5).round().byte().cpu().numpy()
        out = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_LINEAR) for f in img])
        out = out.reshape(B, Fr, size[1], size[0], 3)
        return np.repeat(out, frames_per_latent, axis=1)


class ToyTextEncoder(nn.Module):
    """Word-level hashing tokenizer, an embedding and two small transformer layers; zero-padded output."""

    VOCAB = 512

    def __init__(self, text_dim: int, text_len: int):
        super().__init__()
        self.text_len = text_len
        self.embed = nn.Embedding(self.VOCAB, text_dim)
        layer = nn.TransformerEncoderLayer(text_dim, nhead=max(1, text_dim // 32), dim_feedforward=2 * text_dim,
                                           dropout=0.0, batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, num_layers=2, enable_nested_tensor=False)

    def tokenize(self, text: str) -> list[int]:
        """Token ids of ``text``: its lower-case words hashed into the vocabulary (at most ``text_len``)."""
        words = re.findall(r"[a-z0-9]+", (text or "").lower())[:self.text_len]
        return [1 + zlib.crc32(w.encode()) % (self.VOCAB - 1) for w in words]

    def encode(self, texts: list[str]) -> torch.Tensor:
        """Text features ``(B, L, D)`` of ``texts``."""
        device = self.embed.weight.device
        out = torch.zeros(len(texts), self.text_len, self.embed.embedding_dim, device=device)
        for i, t in enumerate(texts):
            ids = self.tokenize(t)
            if ids:
                out[i, :len(ids)] = self.encoder(self.embed(torch.tensor([ids], device=device)))[0]
        return out


def instruction_text(sample) -> str:
    """The text condition of a sample: its route command and optional instruction."""
    parts = []
    if sample.command is not None:
        parts.append({"left": "turn left", "right": "turn right", "straight": "go straight"}[sample.command])
    if sample.instruction:
        parts.append(sample.instruction)
    return " ".join(parts)


_RELEASE_COMMANDS = {"left": "turn left", "straight": "go straight", "right": "turn right"}


def release_prompt(sample) -> str:
    """The UNIVERSE release's prompt of a sample.

    ``_build_prompt_fixed(command, speed)`` as published in its successor DriveVA's ``navsim_dataset.py``: the
    command and a speed band (< 5, < 15 m/s, faster) in a fixed sentence, and the speed to two decimals.
    """
    cmd = _RELEASE_COMMANDS.get(sample.command, "unknown")
    speed = float(np.hypot(*sample.ego_velocity[:2]))
    band = "at low speed" if speed < 5.0 else "at moderate speed" if speed < 15.0 else "at highway speed"
    trend = {"turn left": "turning left with controlled steering",
             "turn right": "turning right with controlled steering"}.get(cmd, "driving straight ahead with stable lane "
                                                                          "keeping")
    return ("A high-quality, photorealistic dashboard camera view of autonomous driving. "
            f"Based on the past 2 seconds video showing {trend}, "
            "predict and generate the next 4 seconds of realistic driving continuation, "
            f"following command: {cmd}. "
            f"Keep temporal consistency, realistic physics, and smooth motion, moving {band}. "
            f"[Technical: speed {speed:.2f}m/s]")
