"""The ``wan22`` backend: Wan2.2's VAE and umT5 text encoder behind the codec protocols.

diffusers ``AutoencoderKLWan`` and transformers ``UMT5EncoderModel`` behind the codec and text-encoder
protocols of :mod:`.codec` (extra ``vatools[wan]``).

Everything loads from a local diffusers-layout folder only (``vae/``, ``text_encoder/``, ``tokenizer/``;
``local_files_only=True``, nothing is downloaded). The latent normalisation ``z' = (z - mean) / std`` is done
here, explicitly: ``AutoencoderKLWan`` does not apply ``latents_mean``/``latents_std`` itself, and a config
whose arrays do not have ``z_dim`` entries (e.g. the 16-value Wan2.1 defaults on a 48-channel VAE) is refused.
Text: the encoder output is cut to each prompt's true length and zero-padded to ``text_len`` (no key mask),
as Wan does with umT5. :func:`load_wan_transformer` maps a ``WanTransformer3DModel``'s weights onto the
UNIVERSE DiT (the block layout is the same); the trajectory modules keep their zero-initialised heads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def _require():
    try:
        import diffusers  # noqa: F401
        import transformers  # noqa: F401
    except ImportError as exc:
        from vatools.errors import MissingExtraError
        raise MissingExtraError("the wan22 backend needs the 'wan' extra: pip install 'vatools[wan]'") from exc


class Wan22Codec:
    """Wan2.2 VAE as a :class:`~vatools.plugins.universe.codec.PatchPCACodec`-compatible codec.

    Causal: the first latent frame encodes the first frame and each further one 4 frames, so a clip's first
    latents depend only on its first frames. UNIVERSE therefore encodes history + future as one clip for its
    targets and decodes the clean history latents with the generated ones (``causal = True``). Frames of
    another size are resized (bilinear) to ``image_hw`` first, a multiple of the VAE's stride.
    """

    causal = True

    def __init__(self, root, device: str = "cpu", dtype=torch.float32, image_hw: tuple[int, int] | None = None):
        _require()
        from diffusers import AutoencoderKLWan

        self.vae = AutoencoderKLWan.from_pretrained(str(Path(root)), subfolder="vae", local_files_only=True,
                                                    torch_dtype=dtype).to(device).eval()
        cfg = self.vae.config
        mean, std = list(cfg.latents_mean), list(cfg.latents_std)
        if len(mean) != cfg.z_dim or len(std) != cfg.z_dim:
            raise ValueError(f"{root}/vae: latents_mean/std have {len(mean)}/{len(std)} values for z_dim "
                             f"{cfg.z_dim}; the normalisation would silently mismatch")
        shape = (1, cfg.z_dim, 1, 1, 1)
        self.mean = torch.tensor(mean, dtype=torch.float32).view(shape)
        self.std = torch.tensor(std, dtype=torch.float32).view(shape)
        self.channels = cfg.z_dim
        self.device, self.dtype = device, dtype
        self.image_hw = image_hw

    @torch.no_grad()
    def encode(self, clips: np.ndarray, latent_frames: int | None = None) -> torch.Tensor:
        """uint8 ``(B, T, H, W, 3)`` -> normalised ``(B, z_dim, 1 + (T - 1) / 4, H / 16, W / 16)``."""
        if self.image_hw is not None and tuple(clips.shape[2:4]) != tuple(self.image_hw):
            import cv2

            h, w = self.image_hw
            clips = np.stack([np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR) for f in clip])
                              for clip in clips])
        x = torch.from_numpy(np.ascontiguousarray(clips)).permute(0, 4, 1, 2, 3).float() / 127.5 - 1.0
        z = self.vae.encode(x.to(self.device, self.dtype)).latent_dist.mode().float().cpu()
        if latent_frames is not None and z.shape[2] != latent_frames:
            raise ValueError(f"{clips.shape[1]} frames give {z.shape[2]} latent frames, not {latent_frames}")
        return (z - self.mean) / self.std

    @torch.no_grad()
    def decode(self, z: torch.Tensor) -> np.ndarray:
        """Normalised latents -> uint8 ``(B, T, H, W, 3)``."""
        x = self.vae.decode((z * self.std + self.mean).to(self.device, self.dtype)).sample.float().cpu()
        return ((x.clamp(-1, 1) + 1) * 127.5).round().byte().permute(0, 2, 3, 4, 1).numpy()


class UMT5TextEncoder:
    """umT5 encoder outputs, cut to the prompt length and zero-padded to ``text_len``."""

    def __init__(self, root, text_len: int = 512, device: str = "cpu", dtype=torch.float32):
        _require()
        from transformers import AutoTokenizer, UMT5EncoderModel

        root = str(Path(root))
        self.tokenizer = AutoTokenizer.from_pretrained(root, subfolder="tokenizer", local_files_only=True)
        self.model = UMT5EncoderModel.from_pretrained(root, subfolder="text_encoder", local_files_only=True,
                                                      torch_dtype=dtype)
        self.model = self.model.to(device).eval()
        self.text_len, self.device = text_len, device

    @torch.no_grad()
    def encode(self, texts: list[str]) -> torch.Tensor:
        """umT5 features ``(B, L, D)`` of ``texts``."""
        batch = self.tokenizer(list(texts), padding="max_length", truncation=True, max_length=self.text_len,
                               return_tensors="pt")
        ids, mask = batch["input_ids"].to(self.device), batch["attention_mask"].to(self.device)
        hidden = self.model(input_ids=ids, attention_mask=mask).last_hidden_state.float().cpu()
        lens = mask.sum(1).cpu()
        out = torch.zeros(len(texts), self.text_len, hidden.shape[-1])
        for i, n in enumerate(lens.tolist()):
            out[i, :n] = hidden[i, :n]
        return out


def video_out_from_wan(value: torch.Tensor, p: int, c: int) -> torch.Tensor:
    """Wan's output projection (weight or bias) with rows ``(p_h, p_w, C)`` as the DiT's ``(C, p_h, p_w)``."""
    if value.dim() == 2:
        return value.reshape(p, p, c, -1).permute(2, 0, 1, 3).reshape(c * p * p, -1)
    return value.reshape(p, p, c).permute(2, 0, 1).reshape(-1)


def wan_transformer_state(wan_state: dict, cfg, backbones: int = 1) -> dict:
    """Map a diffusers ``WanTransformer3DModel`` state dict onto :class:`~.dit.UniverseDiT` parameter names.

    See :func:`map_wan_state`, which also names the Wan keys nothing took.
    """
    return map_wan_state(wan_state, cfg, backbones)[0]


def map_wan_state(wan_state: dict, cfg, backbones: int = 1) -> tuple[dict, list[str]]:
    """``(mapped state, unused Wan keys)`` of a diffusers ``WanTransformer3DModel`` state dict.

    The block layout is the same (diffusers' ``norm2`` is the affine cross-attention norm, ours ``norm3``).
    The video patch embedding (a Conv3d) becomes a Linear on ``(C, p, p)`` patches, and the output projection's
    rows are reordered from diffusers' ``(p_h, p_w, C)`` to ``(C, p_h, p_w)``. The trajectory and velocity
    modules and the modality embeddings have no Wan counterpart and keep their initialisation. With
    ``backbones=2`` (the Two-DiT variant) both backbones start from the same weights.
    """
    p, c = cfg.patch, cfg.latent_channels
    out: dict = {}
    unused = []
    pairs = {"condition_embedder.time_embedder.linear_1": "time_embedding.0",
             "condition_embedder.time_embedder.linear_2": "time_embedding.2",
             "condition_embedder.time_proj": "time_projection.1"}
    block = {"attn1.to_q": "q", "attn1.to_k": "k", "attn1.to_v": "v", "attn1.to_out.0": "o",
             "attn1.norm_q": "norm_q", "attn1.norm_k": "norm_k", "attn2.to_q": "cq", "attn2.to_k": "ck",
             "attn2.to_v": "cv", "attn2.to_out.0": "co", "attn2.norm_q": "norm_cq", "attn2.norm_k": "norm_ck",
             "norm2": "norm3", "ffn.net.0.proj": "ffn.0", "ffn.net.2": "ffn.2"}
    for key, value in wan_state.items():
        name, _, leaf = key.rpartition(".")
        before = len(out)
        for b in range(backbones):
            if name in pairs:
                out[f"backbones.{b}.{pairs[name]}.{leaf}"] = value
            elif key.startswith("blocks."):
                _, i, rest = key.split(".", 2)
                if rest == "scale_shift_table":
                    out[f"backbones.{b}.blocks.{i}.modulation"] = value
                else:
                    sub, _, leaf2 = rest.rpartition(".")
                    if sub in block:
                        out[f"backbones.{b}.blocks.{i}.{block[sub]}.{leaf2}"] = value
        if name == "condition_embedder.text_embedder.linear_1":
            out[f"text_proj.0.{leaf}"] = value
        elif name == "condition_embedder.text_embedder.linear_2":
            out[f"text_proj.2.{leaf}"] = value
        elif key == "patch_embedding.weight":
            out["video_in.weight"] = value.reshape(value.shape[0], -1)
        elif key == "patch_embedding.bias":
            out["video_in.bias"] = value
        elif key == "scale_shift_table":
            out["video_head_mod"] = value
        elif key in ("proj_out.weight", "proj_out.bias"):
            out[f"video_out.{leaf}"] = video_out_from_wan(value, p, c)
        if len(out) == before:
            unused.append(key)
    return out, unused


def load_wan_transformer(dit, root=None, state: dict | None = None, dtype=None) -> list[str]:
    """Load Wan2.2 transformer weights into ``dit``.

    From a local diffusers folder's ``transformer/`` (read in ``dtype``, default the DiT's: bf16 weights are
    never expanded to a float32 copy) or a state dict; returns the UniverseDiT parameters that stay as
    initialised (the trajectory-side modules).
    """
    if state is None:
        _require()
        from diffusers import WanTransformer3DModel
        state = WanTransformer3DModel.from_pretrained(str(Path(root)), subfolder="transformer", local_files_only=True,
                                                      torch_dtype=dtype or dit.dtype).state_dict()
    mapped = wan_transformer_state(state, dit.cfg, backbones=len(dit.backbones))
    own = dit.state_dict()
    bad = [k for k, v in mapped.items() if k not in own or own[k].shape != v.shape]
    if bad:
        raise ValueError(f"Wan weights do not fit this UniverseConfig (dim, heads, layers, ffn, latent channels, "
                         f"patch, text_dim): first mismatches {bad[:3]}")
    dit.load_state_dict(mapped, strict=False)
    return sorted(set(own) - set(mapped))


def wan_config(root, **overrides):
    """The :class:`~.config.UniverseConfig` of a diffusers Wan2.2 folder.

    The ``wan22-5b`` preset with the transformer's geometry (``transformer/config.json``) and Wan's velocity
    convention; ``overrides`` replace fields.
    """
    import json

    from .config import UniverseConfig

    path = Path(root) / "transformer" / "config.json"
    try:
        t = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: not a diffusers WanTransformer3DModel config ({exc})") from None
    geometry = {"dim": t["num_attention_heads"] * t["attention_head_dim"], "heads": t["num_attention_heads"],
                "layers": t["num_layers"], "ffn": t["ffn_dim"], "latent_channels": t["in_channels"],
                "text_dim": t["text_dim"], "freq_dim": t["freq_dim"], "patch": t["patch_size"][-1],
                "eps": t.get("eps", 1e-6), "velocity": "wan"}
    return UniverseConfig.preset("wan22-5b", **{**geometry, **overrides})
