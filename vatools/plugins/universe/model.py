"""``Universe``: the DiT with its codec and text encoder, the flow-matching loss and the Euler sampler.

Inputs per sample: ``history_frames`` CAM_FRONT frames (encoded to ``hist_latent_frames`` latent frames), the
ego velocity (the C velocity token) and the route command / instruction as text. Outputs: ``traj_points``
waypoints (x, y, yaw; ego frame, metres, radians) and, in video modes, ``future_frames`` frames decoded from
``fut_latent_frames`` latent frames. Waypoints are modelled relative to a constant-velocity rollout of the
current velocity, divided by ``traj_scale`` per axis.

Noise: each sample's trajectory noise comes from its own generator seeded by (seed, token), and its video
noise from another, so the modes see the same noise and a prediction does not depend on its batch. The
generators run on the CPU and the noise is moved to the model's device, so a seed gives the same noise on
every device.

Device and precision: every tensor the sampler creates follows the model's device (:attr:`Universe.device`);
the DiT may run in bfloat16 (inputs are cast at its embeddings) while the sampler state, the codec and the
text encoder stay float32.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import nn

from vatools.schema import load_frame

from . import flow
from .codec import PatchPCACodec, ToyTextEncoder, instruction_text, release_prompt
from .config import UniverseConfig
from .dit import UniverseDiT

MODES = ("trajectory", "video", "joint")
#: the release's waypoint ranges (x, y, heading): lower ends and widths
RELEASE_RANGES = torch.tensor([[-1.57, -19.68, -1.67], [66.74, 42.0, 3.53]], dtype=torch.float32)


@dataclass
class Conditioning:
    """A batch's conditioning: history latents, velocity, text and the constant-velocity rollout."""
    tokens: list[str]
    hist: torch.Tensor          # (B, C, Fh, h, w)
    velocity: torch.Tensor      # (B, 2)
    texts: list[str]
    cv: torch.Tensor            # (B, K, 3) constant-velocity rollout
    dt_s: float


def _history_clip(sample, n: int) -> np.ndarray:
    """The last ``n`` history frames (oldest first); fewer is an error, never a repeated current frame."""
    refs = sample.history_frames
    if len(refs) < n:
        raise ValueError(f"sample {sample.token!r} has {len(refs)} history frames and this UNIVERSE preset needs {n}: "
                         f"load the dataset with history={n} (e.g. --dataset-option history={n})")
    return np.stack([load_frame(r) for r in refs[len(refs) - n:]])


def _future_clip(refs, n: int) -> np.ndarray:
    """``n`` future frames, the last repeated past the scene end (training targets only)."""
    frames = [load_frame(r) for r in refs]
    frames = frames + [frames[-1]] * (n - len(frames))
    return np.stack(frames[:n])


class Universe(nn.Module):
    """UNIVERSE: the DiT, its codec and text encoder, the flow-matching loss and the sampler."""
    def __init__(self, cfg: UniverseConfig, codec=None, text_encoder=None):
        super().__init__()
        self.cfg = cfg
        self.dit = UniverseDiT(cfg)
        self.codec = codec if codec is not None else PatchPCACodec(cfg.latent_channels, cfg.image_hw)
        self.text_encoder = text_encoder if text_encoder is not None else ToyTextEncoder(cfg.text_dim, cfg.text_len)
        self.register_buffer("traj_scale", torch.tensor(cfg.traj_scale, dtype=torch.float32))

    @property
    def device(self) -> torch.device:
        """Where the model's tensors live."""
        return self.traj_scale.device

    # ------------------------------------------------------------------------------------ data
    def condition(self, samples) -> Conditioning:
        """The :class:`Conditioning` of ``samples`` (history frames, velocity, command text)."""
        cfg = self.cfg
        if any(not s.history_frames for s in samples):
            raise ValueError("a sample without frames cannot condition UNIVERSE")
        hist = np.stack([_history_clip(s, cfg.history_frames) for s in samples])
        dt = samples[0].trajectory_dt_s
        if any(abs(s.trajectory_dt_s - dt) > 1e-9 for s in samples):
            raise ValueError("a batch mixes trajectory step lengths")
        vel = torch.tensor(np.stack([s.ego_velocity for s in samples]), dtype=torch.float32)
        t = dt * torch.arange(1, cfg.traj_points + 1, dtype=torch.float32)
        cv = torch.zeros(len(samples), cfg.traj_points, 3)
        cv[..., :2] = t[None, :, None] * vel[:, None, :]
        return Conditioning([s.token for s in samples], self.codec.encode(hist, cfg.hist_latent_frames).to(self.device),
                            vel.to(self.device), [self.text_of(s) for s in samples], cv.to(self.device), dt)

    def text_of(self, sample) -> str:
        """The text condition: vatools' command text, or the release's prompt in release mode."""
        return release_prompt(sample) if self.cfg.trajectory_modules == "release" else instruction_text(sample)

    def targets(self, samples, cond: Conditioning):
        """Normalised GT waypoints ``(B, K, 3)`` with validity, and future latents ``(B, C, Ff, h, w)``."""
        cfg = self.cfg
        K = cfg.traj_points
        traj = torch.zeros(len(samples), K, 3)
        valid = torch.zeros(len(samples), K, dtype=torch.bool)
        for i, s in enumerate(samples):
            n = min(K, s.horizon)
            traj[i, :n] = torch.tensor(s.trajectory[:n], dtype=torch.float32)
            valid[i, :n] = torch.tensor(s.trajectory_valid[:n])
        traj, valid = traj.to(self.device), valid.to(self.device)
        y0 = self.normalise(traj, cond)
        fut = None
        if cfg.lambda_vid > 0:
            clips = np.stack([_future_clip(s.future_frames or s.history_frames[-1:], cfg.future_frames)
                              for s in samples])
            if getattr(self.codec, "causal", False):     # a causal VAE encodes history + future as one clip
                hist = np.stack([_history_clip(s, cfg.history_frames) for s in samples])
                z = self.codec.encode(np.concatenate([hist, clips], 1), cfg.hist_latent_frames + cfg.fut_latent_frames)
                fut = z[:, :, cfg.hist_latent_frames:].to(self.device)
            else:
                fut = self.codec.encode(clips, cfg.fut_latent_frames).to(self.device)
        return y0, valid, fut

    # ------------------------------------------------------------------------------------ training
    def loss(self, cond: Conditioning, y0_a, valid, y0_v=None, generator=None, loss_weight: str = "uniform") -> dict:
        """``L = L_act + lambda_vid L_vid`` at one flow time per sample (shared by V and A).

        ``generator`` is a CPU generator: draws are made there and moved to the model's device.
        ``loss_weight="release"`` weights each sample by the release's timestep weight
        (:func:`.flow.release_loss_weight`), ``"uniform"`` does not.
        """
        if loss_weight not in ("uniform", "release"):
            raise ValueError(f"loss_weight must be 'uniform' or 'release', got {loss_weight!r}")
        B, dev = y0_a.shape[0], self.device
        p = flow.sample_p(B, self.cfg.shift, generator).to(dev)
        w = (flow.release_loss_weight(p, self.cfg.shift).to(dev) if loss_weight == "release"
             else torch.ones(B, device=dev))
        text = self.text_encoder.encode(cond.texts).to(self.device)
        eps_a = torch.randn(y0_a.shape, generator=generator).to(dev)
        ya = flow.noisy(y0_a, eps_a, p)
        if self.cfg.clamp_trajectory:
            ya = ya.clamp(-1, 1)
        groups = {"C": self.dit.embed_context(cond.hist, cond.velocity), "A": self.dit.embed_traj(ya)}
        use_video = self.cfg.lambda_vid > 0 and y0_v is not None
        if use_video:
            eps_v = torch.randn(y0_v.shape, generator=generator).to(dev)
            groups["V"] = self.dit.embed_video(flow.noisy(y0_v, eps_v, p))
        out = self.dit.forward_groups(groups, p, text_emb=text)
        sign = -1.0 if self.cfg.velocity == "wan" else 1.0      # Wan's network predicts eps - x0 = -v
        err = (out["A"].float() - sign * flow.target(y0_a, eps_a)).pow(2).mean(-1)
        l_act = (err * valid * w[:, None]).sum() / valid.sum().clamp_min(1)
        total = l_act
        l_vid = torch.zeros((), device=dev)
        if use_video:
            sq = (out["V"].float() - sign * flow.target(y0_v, eps_v)).pow(2)
            l_vid = sq.mean() if loss_weight == "uniform" else (sq.flatten(1).mean(1) * w).mean()
            total = l_act + self.cfg.lambda_vid * l_vid
        return {"loss": total, "l_act": l_act.detach(), "l_vid": l_vid.detach()}

    # ------------------------------------------------------------------------------------ sampling
    def _noise(self, tokens, shape, seed: int, stream: int) -> torch.Tensor:
        out = []
        for tok in tokens:
            g = torch.Generator().manual_seed((seed * 1_000_003 + zlib.crc32(tok.encode()) * 2 + stream) % 2**63)
            out.append(torch.randn(shape, generator=g))
        return torch.stack(out).to(self.device)

    @torch.no_grad()
    def sample(self, cond: Conditioning, mode: str = "trajectory", steps: int | None = None, seed: int = 0,
               cache: bool = True, attention: str = "split", noise: dict | None = None) -> dict:
        """Euler sampling of the active groups: ``trajectory`` -> {A}, ``video`` -> {V}, ``joint`` -> {V, A}.

        ``cache`` prefills C once (exact under ``mdvm``/``va_open``; ignored for ``full``). ``noise`` overrides
        the initial noise per group (tests). Returns normalised waypoints ``"A"`` and/or latents ``"V"``.
        """
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        cfg = self.cfg
        steps = steps or cfg.steps
        active = {"trajectory": ("A",), "video": ("V",), "joint": ("V", "A")}[mode]
        B = len(cond.tokens)
        h, w = cfg.latent_hw
        ys = {}
        if "A" in active:
            ys["A"] = self._noise(cond.tokens, (cfg.traj_points, 3), seed, 0)
            if cfg.clamp_trajectory:
                ys["A"] = ys["A"].clamp(-1, 1)
        if "V" in active:
            ys["V"] = self._noise(cond.tokens, (cfg.latent_channels, cfg.fut_latent_frames, h, w), seed, 1)
        if noise:
            ys.update({g: v.to(self.device, torch.float32).clone() for g, v in noise.items() if g in active})
        text = self.text_encoder.encode(cond.texts).to(self.device)
        ctx = self.dit.embed_context(cond.hist, cond.velocity)
        kv = self.dit.prefill(ctx, text, active) if cache and cfg.mask != "full" else None
        grid = flow.p_grid(steps, cfg.shift)
        for k in range(steps):
            p = torch.full((B,), float(grid[k]), device=self.device)
            groups = {g: (self.dit.embed_traj(ys[g]) if g == "A" else self.dit.embed_video(ys[g])) for g in active}
            if kv is None:
                groups["C"] = ctx
            v = self.dit.forward_groups(groups, p, text_emb=text, cache=kv, attention=attention)
            for g in active:
                vel = v[g].float() if cfg.velocity == "paper" else flow.from_wan_velocity(v[g].float())
                ys[g] = flow.euler_step(ys[g], vel, float(grid[k]), float(grid[k + 1]))
                if g == "A" and cfg.clamp_trajectory:
                    ys[g] = ys[g].clamp(-1, 1)
        return ys

    def normalise(self, traj: torch.Tensor, cond: Conditioning) -> torch.Tensor:
        """Ego-frame waypoints ``(B, K, 3)`` -> the network's trajectory space.

        vatools: relative to the constant-velocity rollout, divided by ``traj_scale``; ``release``: the UNIVERSE
        release's fixed ranges mapped onto [-1, 1] (x in [-1.57, 65.17] m, y in [-19.68, 22.32] m, heading in
        [-1.67, 1.86] rad; ``WanVideoPipeline.norm_trajectory``).
        """
        if self.cfg.trajectory_modules == "release":
            lo, span = RELEASE_RANGES.to(traj.device).unbind(0)
            return 2 * (traj - lo) / span - 1
        return (traj - cond.cv) / self.traj_scale

    def denormalise(self, a: torch.Tensor, cond: Conditioning) -> torch.Tensor:
        """Inverse of :meth:`normalise`."""
        if self.cfg.trajectory_modules == "release":
            lo, span = RELEASE_RANGES.to(a.device).unbind(0)
            return (a + 1) / 2 * span + lo
        return a * self.traj_scale + cond.cv

    def waypoints(self, cond: Conditioning, a: torch.Tensor) -> np.ndarray:
        """Normalised waypoints -> ego-frame ``(B, K, 3)``."""
        return self.denormalise(a.float(), cond).double().cpu().numpy()

    def frames(self, v: torch.Tensor, size: tuple[int, int], cond: Conditioning | None = None) -> np.ndarray:
        """Decoded uint8 frames ``(B, F, H, W, 3)`` of video latents ``v`` at ``size = (W, H)``.

        A causal codec (Wan's VAE) decodes the clean history latents of ``cond`` and ``v`` as one clip, and
        the history's frames are dropped after.
        """
        cfg = self.cfg
        if not getattr(self.codec, "causal", False):
            return self.codec.decode(v, size, cfg.future_frames // cfg.fut_latent_frames)
        if cond is None:
            raise ValueError("a causal codec decodes the future after the history: pass the conditioning")
        clip = self.codec.decode(torch.cat([cond.hist.float().cpu(), v.float().cpu()], 2))
        future = clip[:, cfg.history_frames:cfg.history_frames + cfg.future_frames]
        if future.shape[2:4] != (size[1], size[0]):
            future = np.stack([np.stack([cv2.resize(f, size, interpolation=cv2.INTER_LINEAR) for f in clip_])
                               for clip_ in future])
        return future
