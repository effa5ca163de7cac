"""The wan22 backend on tiny randomly initialised instances of diffusers' AutoencoderKLWan and transformers'
UMT5EncoderModel, saved and reloaded from local files only (no download)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

diffusers = pytest.importorskip("diffusers", reason="diffusers (the optional wan extra) is not installed")
transformers = pytest.importorskip("transformers", reason="transformers (the optional wan extra) is not installed")


@pytest.fixture(scope="module")
def wan_root(tmp_path_factory):
    import os

    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast, UMT5Config, UMT5EncoderModel

    os.environ["HF_HUB_OFFLINE"] = "1"
    root = tmp_path_factory.mktemp("wan22")
    torch.manual_seed(0)
    z = 48
    vae = diffusers.AutoencoderKLWan(base_dim=16, z_dim=z, dim_mult=[1, 2, 4, 4], num_res_blocks=1,
                                     temperal_downsample=[False, True, True], is_residual=True, in_channels=12,
                                     out_channels=12, patch_size=2, scale_factor_spatial=16,
                                     latents_mean=list(np.linspace(-0.5, 0.5, z)), latents_std=list(np.linspace(1, 2, z)))
    vae.save_pretrained(root / "vae")
    vocab = {"<pad>": 0, "</s>": 1, "<unk>": 2, "turn": 3, "left": 4, "go": 5, "straight": 6}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>",
                            unk_token="<unk>").save_pretrained(root / "tokenizer")
    UMT5EncoderModel(UMT5Config(vocab_size=len(vocab), d_model=32, d_kv=8, d_ff=64, num_layers=2, num_heads=4)
                     ).save_pretrained(root / "text_encoder")
    return root


def test_vae_codec_normalises_explicitly(wan_root):
    from vatools.plugins.universe.wan22 import Wan22Codec

    codec = Wan22Codec(wan_root)
    clip = np.random.default_rng(0).integers(0, 256, (1, 5, 64, 64, 3), dtype=np.uint8)
    z = codec.encode(clip, latent_frames=2)
    assert z.shape == (1, 48, 2, 4, 4)           # causal VAE: 1 + 4k frames -> 1 + k latent frames, stride 16
    raw = codec.vae.encode(torch.from_numpy(clip).permute(0, 4, 1, 2, 3).float() / 127.5 - 1).latent_dist.mode()
    torch.testing.assert_close(z, (raw - codec.mean) / codec.std)
    assert codec.decode(z).shape == (1, 5, 64, 64, 3)


def test_vae_with_wan21_default_normalisation_is_refused(wan_root, tmp_path):
    from vatools.plugins.universe.wan22 import Wan22Codec

    vae = diffusers.AutoencoderKLWan(base_dim=16, z_dim=48, num_res_blocks=1, is_residual=True, in_channels=12,
                                     out_channels=12, patch_size=2, scale_factor_spatial=16)   # 16-value arrays
    vae.save_pretrained(tmp_path / "vae")
    with pytest.raises(ValueError, match="silently mismatch"):
        Wan22Codec(tmp_path)


def test_umt5_text_is_cut_and_zero_padded(wan_root):
    from vatools.plugins.universe.wan22 import UMT5TextEncoder

    enc = UMT5TextEncoder(wan_root, text_len=8)
    out = enc.encode(["turn left", "go straight now"])
    assert out.shape == (2, 8, 32)
    # "turn left" + </s> = 3 tokens: the rest is exactly zero (Wan pads and attends without a key mask)
    assert out[0, :3].abs().sum() > 0 and not out[0, 3:].any()
