"""The UNIVERSE diffusion transformer: shared blocks over three token groups under a visibility mask.

Groups (see :mod:`.config`): ``C`` (clean history latents + the ego-velocity token, timestep 0), ``V`` (noisy
future video latents), ``A`` (noisy future waypoints); V and A share one flow time p. Every sub-layer except
self-attention is per token. Self-attention realises the Modality-Decoupling Visibility Mask by splitting
the queries by group, each group attending to [K_C ; K_g] (``mdvm``): C sees only C, V sees C and V, A sees C
and A, so an absent group costs nothing and trajectory-only inference is exactly the joint trajectory.
``va_open`` lets V and A see each other (C still sees only C); ``full`` is plain full attention (no mask).

Block (Wan2.2 order): LN -> adaLN modulate -> self-attention (q/k RMS-normed, rotary positions) -> gated
residual; affine LN -> cross-attention to text -> residual; LN -> modulate -> GELU FFN -> gated residual. The
modulation is computed once per (group, step) from the group's timestep (``t = 1000 (1 - p)``; 0 for C).
Positions: video tokens use 3-D rotary embeddings of (absolute latent frame, row, column); the velocity token
and the K waypoints use a 1-D rotary over the full head dimension at temporal positions ``hist_latent_frames``
and ``linspace(hist_latent_frames, hist + fut - 1, K)``, the same whether V is present or not.

adaLN-Zero initialisation: modulation tables and projections and the heads' last layers start at zero, so
every block is the identity at init; :meth:`UniverseDiT.perturb` randomises them for wiring tests.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import UniverseConfig

GROUP_ORDER = ("C", "V", "A")


def visibility(cfg_mask: str, present=("C", "V", "A")) -> dict[str, tuple[str, ...]]:
    """The key groups each query group attends to."""
    if cfg_mask == "mdvm":
        keys = {"C": ("C",), "V": ("C", "V"), "A": ("C", "A")}
    elif cfg_mask == "va_open":
        keys = {"C": ("C",), "V": ("C", "V", "A"), "A": ("C", "V", "A")}
    else:
        keys = {g: ("C", "V", "A") for g in GROUP_ORDER}
    return {g: tuple(k for k in keys[g] if k in present) for g in present}


def visibility_matrix(counts: dict[str, int], cfg_mask: str) -> torch.Tensor:
    """``(L, L)`` boolean (True = may attend) over the concatenated groups in :data:`GROUP_ORDER`."""
    present = [g for g in GROUP_ORDER if counts.get(g)]
    keys = visibility(cfg_mask, present)
    gid = torch.cat([torch.full((counts[g],), i) for i, g in enumerate(present)])
    allowed = torch.zeros(len(gid), len(gid), dtype=torch.bool)
    for i, g in enumerate(present):
        for k in keys[g]:
            allowed[(gid == i)[:, None] & (gid == present.index(k))[None, :]] = True
    return allowed


def sinusoid(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Wan's timestep embedding: cos then sin of ``t`` (0 ... 1000) at ``dim / 2`` frequencies."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float64, device=t.device) / half)
    args = t.double()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], -1).float()


def rope_angles(positions: torch.Tensor, dim: int, theta: float = 10000.0) -> torch.Tensor:
    """``(..., dim / 2)`` rotary angles of scalar positions."""
    freqs = 1.0 / theta ** (torch.arange(0, dim, 2, dtype=torch.float64, device=positions.device) / dim)
    return positions.double()[..., None] * freqs


def apply_rope(x: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
    """Rotate ``x (B, H, L, D)`` pairwise by ``angles (L, D/2)``."""
    cos, sin = torch.cos(angles).to(x.dtype), torch.sin(angles).to(x.dtype)
    x1, x2 = x[..., 0::2], x[..., 1::2]
    out = torch.stack([x1 * cos - x2 * sin, x1 * sin + x2 * cos], -1)
    return out.flatten(-2)


class RMSNorm(nn.Module):
    """Root-mean-square normalisation with a learned scale."""
    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.eps = eps

    def forward(self, x):
        """``x`` normalised over its last axis."""
        x32 = x.float()
        return (x32 * torch.rsqrt(x32.pow(2).mean(-1, keepdim=True) + self.eps)).to(x.dtype) * self.weight


class Block(nn.Module):
    """One adaLN-Zero transformer block: group-split self-attention, text cross-attention, MLP."""
    def __init__(self, cfg: UniverseConfig):
        super().__init__()
        d = cfg.dim
        self.heads = cfg.heads
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False, eps=cfg.eps)
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))
        self.norm_q, self.norm_k = RMSNorm(d, cfg.eps), RMSNorm(d, cfg.eps)
        self.norm3 = nn.LayerNorm(d, eps=cfg.eps)
        self.cq, self.ck, self.cv, self.co = (nn.Linear(d, d) for _ in range(4))
        self.norm_cq, self.norm_ck = RMSNorm(d, cfg.eps), RMSNorm(d, cfg.eps)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False, eps=cfg.eps)
        self.ffn = nn.Sequential(nn.Linear(d, cfg.ffn), nn.GELU(approximate="tanh"), nn.Linear(cfg.ffn, d))
        self.modulation = nn.Parameter(torch.zeros(1, 6, d))

    def _split(self, x):
        B, L, _ = x.shape
        return x.view(B, L, self.heads, -1).transpose(1, 2)

    def qkv(self, x, mod, angles):
        """Post-norm, post-rotary ``(q, k, v)`` of ``x`` and its modulated input."""
        shift, scale = mod[:, 0:1], mod[:, 1:2]
        h = self.norm1(x.float()) * (1 + scale) + shift
        h = h.to(x.dtype)
        q = apply_rope(self._split(self.norm_q(self.q(h))), angles)
        k = apply_rope(self._split(self.norm_k(self.k(h))), angles)
        return q, k, self._split(self.v(h))

    def text_kv(self, text):
        """Keys and values of the text tokens for the cross-attention (computed once per sample)."""
        return self._split(self.norm_ck(self.ck(text))), self._split(self.cv(text))

    def finish(self, x, attn, mod, text_kv):
        """Everything after self-attention for one group (per-token ops only)."""
        B, H, L, D = attn.shape
        x = x + (mod[:, 2:3] * self.o(attn.transpose(1, 2).reshape(B, L, H * D)).float()).to(x.dtype)
        q = self._split(self.norm_cq(self.cq(self.norm3(x))))
        c = F.scaled_dot_product_attention(q, *text_kv)
        x = x + self.co(c.transpose(1, 2).reshape(B, L, H * D))
        h = (self.norm2(x.float()) * (1 + mod[:, 4:5]) + mod[:, 3:4]).to(x.dtype)
        return x + (mod[:, 5:6] * self.ffn(h).float()).to(x.dtype)


class Backbone(nn.Module):
    """The blocks plus the time conditioning (one per backbone of the ``two_dit`` variant)."""

    def __init__(self, cfg: UniverseConfig):
        super().__init__()
        d = cfg.dim
        self.time_embedding = nn.Sequential(nn.Linear(cfg.freq_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.time_projection = nn.Sequential(nn.SiLU(), nn.Linear(d, 6 * d))
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.layers))
        self.freq_dim = cfg.freq_dim

    def time(self, t: torch.Tensor):
        """``(embedding (B, d), modulation (B, 6, d))`` of timesteps ``t (B,)``, in the weights' dtype."""
        e = self.time_embedding(sinusoid(t, self.freq_dim).to(self.time_embedding[0].weight.dtype))
        return e, self.time_projection(e).unflatten(1, (6, -1))


class ReleaseTrajectoryEncoder(nn.Module):
    """The UNIVERSE release's ``TrajectoryEncoder``.

    256-wide SiLU MLPs for waypoints and velocity, and one affine LayerNorm over the resulting tokens (per
    token, so normalising the velocity and waypoint tokens apart equals the release's concatenation).
    """

    def __init__(self, dim: int, hidden: int = 256):
        super().__init__()
        self.traj_proj = nn.Sequential(nn.Linear(3, hidden), nn.SiLU(), nn.Linear(hidden, dim))
        self.vel_proj = nn.Sequential(nn.Linear(2, hidden), nn.SiLU(), nn.Linear(hidden, dim))
        self.norm = nn.LayerNorm(dim)


class ReleaseTrajectoryHead(nn.Module):
    """The UNIVERSE release's ``TrajectoryHead``.

    An affine LayerNorm then a SiLU MLP on the waypoint tokens' last hidden states (no time modulation).
    """

    def __init__(self, dim: int, out_dim: int = 3):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.proj = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, out_dim))

    def forward(self, x):
        """Waypoint outputs of hidden states ``x``."""
        return self.proj(self.norm(x.to(self.norm.weight.dtype)))


class UniverseDiT(nn.Module):
    """The network. ``forward_groups`` / ``prefill`` are the two entry points the sampler uses."""

    def __init__(self, cfg: UniverseConfig):
        super().__init__()
        self.cfg = cfg
        d, p, c = cfg.dim, cfg.patch, cfg.latent_channels
        self.video_in = nn.Linear(c * p * p, d)
        self.release = cfg.trajectory_modules == "release"
        if self.release:
            self.trajectory_encoder = ReleaseTrajectoryEncoder(d)
        else:
            self.vel_in = nn.Sequential(nn.Linear(2, d), nn.SiLU(), nn.Linear(d, d))
            self.traj_in = nn.Sequential(nn.Linear(3, d), nn.SiLU(), nn.Linear(d, d))
        self.text_proj = nn.Sequential(nn.Linear(cfg.text_dim, d), nn.GELU(approximate="tanh"), nn.Linear(d, d))
        # C_vid, C_vel, V, A; the release has none
        self.modality = None if self.release else nn.Parameter(torch.randn(4, d) * 0.02)
        n_backbones = 2 if cfg.variant == "two_dit" else 1
        self.backbones = nn.ModuleList(Backbone(cfg) for _ in range(n_backbones))
        self.video_norm = nn.LayerNorm(d, elementwise_affine=False, eps=cfg.eps)
        self.video_head_mod = nn.Parameter(torch.zeros(1, 2, d))
        self.video_out = nn.Linear(d, c * p * p)
        if self.release:
            self.trajectory_head = ReleaseTrajectoryHead(d)
        else:
            self.traj_norm = nn.LayerNorm(d, elementwise_affine=False, eps=cfg.eps)
            self.traj_head_mod = nn.Parameter(torch.zeros(1, 2, d))
            self.traj_out = nn.Sequential(nn.Linear(d, d), nn.GELU(approximate="tanh"), nn.Linear(d, 3))
        self._init()
        # RoPE angles stay float64 (a buffer would be rounded by ``.to(torch.bfloat16)``); one copy per device
        self._angles_by_device = {torch.device("cpu"): self._positions()}

    # ------------------------------------------------------------------------------------ init
    def _init(self):
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        for bb in self.backbones:
            for m in bb.time_embedding:
                if isinstance(m, nn.Linear):
                    nn.init.normal_(m.weight, std=0.02)
            nn.init.zeros_(bb.time_projection[1].weight)       # adaLN-Zero
            nn.init.zeros_(bb.time_projection[1].bias)
        nn.init.zeros_(self.video_out.weight)
        nn.init.zeros_(self.trajectory_head.proj[2].weight if self.release else self.traj_out[2].weight)

    @torch.no_grad()
    def perturb(self, std: float = 0.05, seed: int = 0) -> UniverseDiT:
        """Randomise every zero-initialised tensor (tests: at adaLN-Zero init the blocks are the identity)."""
        g = torch.Generator().manual_seed(seed)
        for p in self.parameters():
            if not p.any():
                p.copy_(torch.randn(p.shape, generator=g) * std)
        return self

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the weights (inputs are cast to it at the embeddings)."""
        return self.video_in.weight.dtype

    def angles(self, group: str, device) -> torch.Tensor:
        """The float64 rotary angles of ``group``'s tokens on ``device``."""
        device = torch.device(device)
        if device not in self._angles_by_device:
            cpu = self._angles_by_device[torch.device("cpu")]
            self._angles_by_device[device] = {g: a.to(device) for g, a in cpu.items()}
        return self._angles_by_device[device][group]

    # ------------------------------------------------------------------------------------ positions
    def _positions(self) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        hd = cfg.head_dim
        d_t = hd - 4 * (hd // 6)
        d_h = d_w = 2 * (hd // 6)
        gh, gw = cfg.grid

        cpu = torch.device("cpu")         # host tables, whatever the default device (e.g. meta) is

        def video(frame0, frames):
            f, r, c = torch.meshgrid(torch.arange(frame0, frame0 + frames, device=cpu), torch.arange(gh, device=cpu),
                                     torch.arange(gw, device=cpu), indexing="ij")
            return torch.cat([rope_angles(f.flatten(), d_t), rope_angles(r.flatten(), d_h),
                              rope_angles(c.flatten(), d_w)], -1)

        hist, fut = cfg.hist_latent_frames, cfg.fut_latent_frames
        vel = rope_angles(torch.tensor([float(hist)], device=cpu), hd)
        traj = rope_angles(torch.linspace(hist, hist + fut - 1, cfg.traj_points, device=cpu), hd)
        return {"C": torch.cat([video(0, hist), vel]), "V": video(hist, fut), "A": traj}

    # ------------------------------------------------------------------------------------ embeddings
    def patchify(self, z: torch.Tensor) -> torch.Tensor:
        """``(B, C, F, H, W)`` latents -> ``(B, F * H/p * W/p, C p p)`` patch vectors (frame-major)."""
        p = self.cfg.patch
        B, C, Fr, H, W = z.shape
        z = z.reshape(B, C, Fr, H // p, p, W // p, p).permute(0, 2, 3, 5, 1, 4, 6)
        return z.reshape(B, Fr * (H // p) * (W // p), C * p * p)

    def unpatchify(self, x: torch.Tensor, frames: int) -> torch.Tensor:
        """Video latents ``(B, C, F, h, w)`` from ``F`` frames of patch tokens."""
        p, (gh, gw), C = self.cfg.patch, self.cfg.grid, self.cfg.latent_channels
        B = x.shape[0]
        x = x.reshape(B, frames, gh, gw, C, p, p).permute(0, 4, 1, 2, 5, 3, 6)
        return x.reshape(B, C, frames, gh * p, gw * p)

    def embed_context(self, hist_latents, velocity):
        """Context tokens: patch-embedded history latents and the velocity token."""
        vid = self.video_in(self.patchify(hist_latents.to(self.dtype)))
        if self.release:                      # the release adds no modality embedding
            enc = self.trajectory_encoder
            return torch.cat([vid, enc.norm(enc.vel_proj(velocity.to(self.dtype)))[:, None]], 1)
        vid = vid + self.modality[0]
        vel = self.vel_in(velocity.to(self.dtype))[:, None] + self.modality[1]
        return torch.cat([vid, vel], 1)

    def embed_video(self, z):
        """Video tokens of noisy future latents ``z``."""
        v = self.video_in(self.patchify(z.to(self.dtype)))
        return v if self.release else v + self.modality[2]

    def embed_traj(self, a):
        """Waypoint tokens of noisy actions ``a``."""
        if self.release:
            enc = self.trajectory_encoder
            return enc.norm(enc.traj_proj(a.to(self.dtype)))
        return self.traj_in(a.to(self.dtype)) + self.modality[3]

    # ------------------------------------------------------------------------------------ core
    def _backbone_for(self, group: str) -> int:
        return 1 if (self.cfg.variant == "two_dit" and group == "A") else 0

    def prefill(self, context_tokens, text_emb, groups=("V", "A")) -> list:
        """Per backbone and layer, the context's and the text's keys and values.

        C sees only C, so its K/V are the same at every flow step; they are computed for the backbones the
        future ``groups`` use (None for the others). Not valid for ``mask="full"``, where C sees the future
        groups.
        """
        if self.cfg.mask == "full":
            raise ValueError("mask='full' lets C see V and A: its keys change every step and cannot be prefilled")
        text = self.text_proj(text_emb.to(self.dtype))
        needed = {self._backbone_for(g) for g in groups}
        caches = []
        for b, bb in enumerate(self.backbones):
            if b not in needed:
                caches.append(None)
                continue
            _, mod_c = bb.time(torch.zeros(context_tokens.shape[0], device=context_tokens.device))
            x, layers = context_tokens, []
            for blk in bb.blocks:
                mod = blk.modulation + mod_c
                q, k, v = blk.qkv(x, mod, self.angles("C", x.device))
                tkv = blk.text_kv(text)
                layers.append({"k": k, "v": v, "text": tkv})
                x = blk.finish(x, F.scaled_dot_product_attention(q, k, v), mod, tkv)
            caches.append(layers)
        return caches

    def forward_groups(self, groups: dict, p: torch.Tensor, text_emb=None, cache=None, attention: str = "split"):
        """One network evaluation; returns the output tokens of every future group.

        ``groups`` maps ``"C"`` (unless ``cache``), ``"V"``, ``"A"`` to token embeddings; ``p (B,)`` is the
        flow time of V and A.

        ``attention="split"`` makes one attention call per query group against its visible key groups;
        ``"mask"`` concatenates everything into one call with a boolean visibility mask (a reference path).
        """
        t_future = 1000.0 * (1.0 - p)
        out = {}
        futures = [g for g in ("V", "A") if g in groups]
        by_backbone: dict[int, list[str]] = {}
        for g in futures:
            by_backbone.setdefault(self._backbone_for(g), []).append(g)
        text = None if cache is not None else self.text_proj(text_emb.to(self.dtype))
        for b, gs in by_backbone.items():
            bb = self.backbones[b]
            _, mod_c = bb.time(torch.zeros_like(p))
            _, mod_f = bb.time(t_future)
            xs = {g: groups[g] for g in gs}
            if cache is None:
                xs["C"] = groups["C"]
            for li, blk in enumerate(bb.blocks):
                kv, tkv = {}, None
                if cache is not None:
                    kv["C"] = (cache[b][li]["k"], cache[b][li]["v"])
                    tkv = cache[b][li]["text"]
                else:
                    tkv = blk.text_kv(text)
                mods = {g: blk.modulation + (mod_c if g == "C" else mod_f) for g in xs}
                qs = {}
                for g, x in xs.items():
                    q, k, v = blk.qkv(x, mods[g], self.angles(g, x.device))
                    qs[g] = q
                    kv[g] = (k, v)
                present = [g for g in GROUP_ORDER if g in kv]
                keys = visibility(self.cfg.mask, present)
                if attention == "split":
                    attn = {g: F.scaled_dot_product_attention(
                        qs[g], torch.cat([kv[k][0] for k in keys[g]], 2), torch.cat([kv[k][1] for k in keys[g]], 2))
                        for g in xs}
                else:
                    attn = self._masked_attention(qs, kv, present, keys)
                xs = {g: blk.finish(x, attn[g], mods[g], tkv) for g, x in xs.items()}
            for g in gs:
                out[g] = xs[g]
        return {g: self._head(g, out[g], t_future) for g in futures}

    def _masked_attention(self, qs, kv, present, keys):
        counts = {g: kv[g][0].shape[2] for g in present}
        total = sum(counts.values())
        allowed = torch.zeros(total, total, dtype=torch.bool, device=kv[present[0]][0].device)
        starts, s = {}, 0
        for g in present:
            starts[g] = s
            s += counts[g]
        for g in present:
            for k in keys[g]:
                allowed[starts[g]:starts[g] + counts[g], starts[k]:starts[k] + counts[k]] = True
        K = torch.cat([kv[g][0] for g in present], 2)
        Vv = torch.cat([kv[g][1] for g in present], 2)
        rows = [g for g in present if g in qs]
        Q = torch.cat([qs[g] for g in rows], 2)
        row_mask = torch.cat([allowed[starts[g]:starts[g] + counts[g]] for g in rows], 0)
        out = F.scaled_dot_product_attention(Q, K, Vv, attn_mask=row_mask)
        res, s = {}, 0
        for g in rows:
            res[g] = out[:, :, s:s + counts[g]]
            s += counts[g]
        return res

    def _head(self, group, x, t_future):
        e, _ = self.backbones[self._backbone_for(group)].time(t_future)
        if group == "V":
            mod = self.video_head_mod + e[:, None]
            h = self.video_norm(x.float()) * (1 + mod[:, 1:2]) + mod[:, 0:1]
            return self.unpatchify(self.video_out(h.to(x.dtype)), self.cfg.fut_latent_frames)
        if self.release:                      # the release's head reads the raw last hidden states
            return self.trajectory_head(x)
        mod = self.traj_head_mod + e[:, None]
        h = self.traj_norm(x.float()) * (1 + mod[:, 1:2]) + mod[:, 0:1]
        return self.traj_out(h.to(x.dtype))
