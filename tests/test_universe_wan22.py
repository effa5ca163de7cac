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
                                     latents_mean=list(np.linspace(-0.5, 0.5, z)),
                                     latents_std=list(np.linspace(1, 2, z)))
    vae.save_pretrained(root / "vae")
    vocab = {"<pad>": 0, "</s>": 1, "<unk>": 2, "turn": 3, "left": 4, "go": 5, "straight": 6}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>",
                            unk_token="<unk>").save_pretrained(root / "tokenizer")
    UMT5EncoderModel(UMT5Config(vocab_size=len(vocab), d_model=32, d_kv=8, d_ff=64, num_layers=2, num_heads=4)
                     ).save_pretrained(root / "text_encoder")
    wan = diffusers.WanTransformer3DModel(patch_size=(1, 2, 2), num_attention_heads=2, attention_head_dim=12,
                                          in_channels=z, out_channels=z, text_dim=32, freq_dim=16, ffn_dim=32,
                                          num_layers=2, cross_attn_norm=True, qk_norm="rms_norm_across_heads",
                                          eps=1e-6, rope_max_seq_len=32)
    with torch.no_grad():
        for p in wan.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    wan.save_pretrained(root / "transformer")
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


def test_wan_transformer_weights_load_into_the_dit_and_compute_the_same():
    """One diffusers WanTransformerBlock and our Block with the mapped weights give the same output, and so do
    the time embedding, the text projection and the video head (random, perturbed tiny instances)."""
    from vatools.plugins.universe import UniverseConfig
    from vatools.plugins.universe.dit import UniverseDiT
    from vatools.plugins.universe.wan22 import load_wan_transformer

    torch.manual_seed(0)
    wan = diffusers.WanTransformer3DModel(patch_size=(1, 2, 2), num_attention_heads=2, attention_head_dim=12,
                                          in_channels=4, out_channels=4, text_dim=8, freq_dim=16, ffn_dim=32,
                                          num_layers=2, cross_attn_norm=True, qk_norm="rms_norm_across_heads",
                                          eps=1e-6, rope_max_seq_len=32).eval()
    with torch.no_grad():
        for p in wan.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    cfg = UniverseConfig(name="wan-tiny", dim=24, heads=2, layers=2, ffn=32, latent_channels=4, latent_hw=(4, 6),
                         hist_latent_frames=1, fut_latent_frames=1, text_dim=8, text_len=5, freq_dim=16)
    dit = UniverseDiT(cfg).eval()
    untouched = load_wan_transformer(dit, state=wan.state_dict())
    assert all(k.split(".")[0] in ("vel_in", "traj_in", "traj_out", "modality", "traj_head_mod") for k in untouched)
    B, t = 2, torch.tensor([300.0, 850.0])
    z = torch.randn(B, 4, 2, 4, 6)                           # 2 latent frames of 4 x 6: 12 tokens
    text = torch.randn(B, 5, 8)
    with torch.no_grad():
        temb, timestep_proj, enc, _ = wan.condition_embedder(t, text, None)
        e, mod = dit.backbones[0].time(t)
        torch.testing.assert_close(e, temb, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(mod, timestep_proj.unflatten(1, (6, -1)), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(dit.text_proj(text), enc, rtol=1e-5, atol=1e-5)
        x = wan.patch_embedding(z).flatten(2).transpose(1, 2)
        torch.testing.assert_close(dit.video_in(dit.patchify(z)), x, rtol=1e-5, atol=1e-5)
        rotary = wan.rope(z)
        angles = torch.cat([dit._positions()["C"][:-1], dit._positions()["V"]])   # frames 0 and 1
        ours, theirs = x.clone(), x.clone()
        for blk_ours, blk_wan in zip(dit.backbones[0].blocks, wan.blocks, strict=True):
            m = blk_ours.modulation + mod
            q, k, v = blk_ours.qkv(ours, m, angles)
            ours = blk_ours.finish(ours, torch.nn.functional.scaled_dot_product_attention(q, k, v), m,
                                   blk_ours.text_kv(enc))
            theirs = blk_wan(theirs, enc, timestep_proj.unflatten(1, (6, -1)), rotary)
        torch.testing.assert_close(ours, theirs, rtol=1e-4, atol=1e-4)
        # the head: diffusers' norm_out / scale_shift_table / proj_out / unpatchify against ours
        shift, scale = (wan.scale_shift_table + temb.unsqueeze(1)).chunk(2, dim=1)
        h = wan.proj_out(wan.norm_out(theirs.float()) * (1 + scale) + shift)
        h = h.reshape(B, 2, 2, 3, 1, 2, 2, 4).permute(0, 7, 1, 4, 2, 5, 3, 6).flatten(6, 7).flatten(4, 5).flatten(2, 3)
        mod_h = dit.video_head_mod + e[:, None]
        hh = dit.video_norm(theirs.float()) * (1 + mod_h[:, 1:2]) + mod_h[:, 0:1]
        mine = dit.unpatchify(dit.video_out(hh), 2)
        torch.testing.assert_close(mine, h, rtol=1e-5, atol=1e-5)


def test_the_5b_transformer_maps_onto_the_dit_key_for_key():
    # Wan2.2-TI2V-5B's transformer (its published config) and the wan22-5b DiT, both on the meta device (no
    # memory, no download): every Wan tensor has a home of the same shape, and only the trajectory-side modules
    # (no Wan counterpart) keep their initialisation
    from vatools.plugins.universe import UniverseConfig
    from vatools.plugins.universe.dit import UniverseDiT
    from vatools.plugins.universe.wan22 import map_wan_state

    with torch.device("meta"):
        wan = diffusers.WanTransformer3DModel(patch_size=(1, 2, 2), num_attention_heads=24, attention_head_dim=128,
                                              in_channels=48, out_channels=48, text_dim=4096, freq_dim=256,
                                              ffn_dim=14336, num_layers=30, cross_attn_norm=True,
                                              qk_norm="rms_norm_across_heads", eps=1e-6, rope_max_seq_len=1024)
        cfg = UniverseConfig.preset("wan22-5b")
        dit = UniverseDiT(cfg)
    state = wan.state_dict()
    assert 4.9e9 < sum(v.numel() for v in state.values()) < 5.1e9                # the 5B model
    mapped, unused = map_wan_state(state, cfg)
    own = dit.state_dict()
    assert unused == []                                                          # nothing unexpected
    assert {k: tuple(v.shape) for k, v in mapped.items()} == {k: tuple(own[k].shape) for k in mapped}
    missing = sorted(set(own) - set(mapped))
    assert {k.split(".")[0] for k in missing} == {"vel_in", "traj_in", "traj_out", "modality", "traj_head_mod"}


#: the tiny folder's geometry: 64 x 96 frames, 4 x 6 latents (the VAE's 16x stride), 8 text tokens
TINY = {"image_hw": (64, 96), "latent_hw": (4, 6), "text_len": 8}


def _wan_samples(n_hist=5, n=2):
    from vatools.schema import Sample

    rng = np.random.default_rng(0)
    return [Sample(token=f"t{i}", dataset="x", scene="s", timestamp_us=0, trajectory=np.zeros((8, 3)),
                   trajectory_valid=np.ones(8, bool), ego_velocity=np.array([5.0, 0.0]), command="straight",
                   history_frames=tuple(rng.integers(0, 255, (48, 80, 3), dtype=np.uint8) for _ in range(n_hist)),
                   future_frames=tuple(rng.integers(0, 255, (48, 80, 3), dtype=np.uint8) for _ in range(8)))
            for i in range(n)]


def test_from_wan_assembles_the_model_and_keeps_wans_conventions(wan_root):
    from vatools.plugins.universe import UniverseModel

    m = UniverseModel.from_wan(wan_root, device="cpu", dtype="fp32", config_overrides=TINY)
    net, cfg = m.model, m.config
    assert cfg.velocity == "wan" and (cfg.dim, cfg.heads, cfg.layers, cfg.latent_channels, cfg.text_dim) == \
        (24, 2, 2, 48, 32)
    assert cfg.history_frames == 5 and not net.dit.modality[0].any() and not net.dit.modality[2].any()
    samples = _wan_samples()
    # 5 frames of another size, resized to 64 x 96 and encoded causally: 1 + 4 / 4 = 2 latent frames
    cond = net.condition(samples)
    assert tuple(cond.hist.shape) == (2, 48, 2, 4, 6)
    joint, traj = net.sample(cond, "joint", steps=2), net.sample(cond, "trajectory", steps=2)
    assert torch.equal(joint["A"], traj["A"])
    preds = m.predict(samples, "joint", steps=2)
    # no camera on these samples: frames at the model's 64 x 96
    assert preds[0].video.shape == (8, 64, 96, 3) and preds[0].trajectory.shape == (8, 3)
    assert net.frames(net.sample(cond, "video", steps=1)["V"], (80, 48), cond).shape == (2, 8, 48, 80, 3)
    with pytest.raises(ValueError, match="has 4 history frames and this UNIVERSE preset needs 5"):
        net.condition(_wan_samples(n_hist=4))
    bf16 = UniverseModel.from_wan(wan_root, device="cpu", dtype="bf16", config_overrides=TINY)
    assert bf16.model.dit.dtype == torch.bfloat16 and bf16.model.dit.video_in.weight.dtype == torch.bfloat16
    assert bf16.model.traj_scale.dtype == torch.float32


def test_the_causal_clip_round_trip_is_diffusers(wan_root):
    # targets encode history + future as one 13-frame clip (4 latent frames, the last 2 the future), and the
    # decode runs on the clean history latents with the future ones and drops the 5 history frames: the same
    # as diffusers' AutoencoderKLWan on that clip
    from vatools.plugins.universe import UniverseModel

    m = UniverseModel.from_wan(wan_root, device="cpu", dtype="fp32", config_overrides=TINY)
    net, samples = m.model, _wan_samples()
    cond = net.condition(samples)
    _, _, fut = net.targets(samples, cond)
    vae, codec = net.codec.vae, net.codec
    import cv2
    clip = np.stack([[cv2.resize(f, (96, 64), interpolation=cv2.INTER_LINEAR)
                      for f in s.history_frames + s.future_frames] for s in samples])
    x = torch.from_numpy(clip).permute(0, 4, 1, 2, 3).float() / 127.5 - 1.0
    with torch.no_grad():
        z = (vae.encode(x).latent_dist.mode() - codec.mean) / codec.std
    torch.testing.assert_close(fut, z[:, :, 2:])
    torch.testing.assert_close(cond.hist, z[:, :, :2])                       # causal: history alone = its prefix
    frames = net.frames(fut, (96, 64), cond)
    with torch.no_grad():                        # the same latents: the clean history, then the future
        ref = vae.decode(torch.cat([cond.hist, fut], 2) * codec.std + codec.mean).sample
    ref = ((ref.clamp(-1, 1) + 1) * 127.5).round().byte().permute(0, 2, 3, 4, 1).numpy()[:, 5:13]
    np.testing.assert_array_equal(frames, ref)


def test_wan_velocity_convention_flips_the_euler_step():
    # the same network under velocity="wan" moves the state the other way: its output is eps - x0 = -v
    from vatools.plugins.universe import Universe, UniverseConfig

    torch.manual_seed(0)
    paper = Universe(UniverseConfig.preset("tiny-test")).eval()
    paper.dit.perturb(0.05)
    wan = Universe(UniverseConfig.preset("tiny-test", velocity="wan")).eval()
    wan.load_state_dict(paper.state_dict())
    from vatools.plugins.universe.model import Conditioning
    cfg = paper.cfg
    h, w = cfg.latent_hw
    cond = Conditioning(["a"], torch.randn(1, cfg.latent_channels, cfg.hist_latent_frames, h, w),
                        torch.tensor([[4.0, 0.0]]), ["go straight"], torch.zeros(1, cfg.traj_points, 3), 0.5)
    y0 = torch.randn(1, cfg.traj_points, 3)
    a = paper.sample(cond, "trajectory", steps=1, noise={"A": y0})["A"]
    b = wan.sample(cond, "trajectory", steps=1, noise={"A": y0})["A"]
    torch.testing.assert_close(a - y0, -(b - y0))


def _release_state(dit, cfg):
    """A checkpoint in the UNIVERSE release's layout (DiffSynth ``WanModel`` names under ``dit.``, with a
    ``pipe.`` prefix on some keys as its trainer writes them), built from ``dit``'s tensors by the inverse rules."""
    p, c = cfg.patch, cfg.latent_channels
    inv_block = {"q": "self_attn.q", "k": "self_attn.k", "v": "self_attn.v", "o": "self_attn.o",
                 "norm_q": "self_attn.norm_q", "norm_k": "self_attn.norm_k", "cq": "cross_attn.q",
                 "ck": "cross_attn.k", "cv": "cross_attn.v", "co": "cross_attn.o", "norm_cq": "cross_attn.norm_q",
                 "norm_ck": "cross_attn.norm_k", "norm3": "norm3", "ffn.0": "ffn.0", "ffn.2": "ffn.2"}
    out = {}
    for key, v in dit.state_dict().items():
        if key.startswith(("trajectory_encoder.", "trajectory_head.")):
            out[key] = v.clone()
        elif key.startswith("backbones.0.blocks."):
            _, _, _, i, rest = key.split(".", 4)
            if rest == "modulation":
                out[f"dit.blocks.{i}.modulation"] = v.clone()
            else:
                sub, _, leaf = rest.rpartition(".")
                out[f"pipe.dit.blocks.{i}.{inv_block[sub]}.{leaf}"] = v.clone()
        elif key.startswith("backbones.0."):
            out["dit." + key[len("backbones.0."):]] = v.clone()
        elif key.startswith("text_proj."):
            out["dit.text_embedding." + key[len("text_proj."):]] = v.clone()
        elif key == "video_in.weight":
            out["dit.patch_embedding.weight"] = v.reshape(v.shape[0], c, 1, p, p).clone()
        elif key == "video_in.bias":
            out["dit.patch_embedding.bias"] = v.clone()
        elif key == "video_head_mod":
            out["dit.head.modulation"] = v.clone()
        elif key == "video_out.weight":
            out["dit.head.head.weight"] = v.reshape(c, p, p, -1).permute(1, 2, 0, 3).reshape(c * p * p, -1).clone()
        elif key == "video_out.bias":
            out["dit.head.head.bias"] = v.reshape(c, p, p).permute(1, 2, 0).reshape(-1).clone()
        else:
            raise AssertionError(f"no release name for {key}")
    out["vae.decoder.conv_in.weight"] = torch.zeros(1)   # pipeline parts the DiT does not hold
    return out


def test_release_checkpoint_keys_all_land(tmp_path, wan_root):
    from safetensors.torch import save_file

    from vatools.plugins.universe import UniverseModel
    from vatools.plugins.universe.dit import UniverseDiT
    from vatools.plugins.universe.release import load_release_state
    from vatools.plugins.universe.wan22 import wan_config

    cfg = wan_config(wan_root, trajectory_modules="release", **TINY)
    torch.manual_seed(1)
    source = UniverseDiT(cfg).perturb(0.1)
    state = _release_state(source, cfg)
    # the release's modules: 256-wide SiLU MLPs with an affine LayerNorm; the head without time modulation
    assert tuple(state["trajectory_encoder.traj_proj.0.weight"].shape) == (256, 3)
    assert tuple(state["trajectory_head.proj.2.weight"].shape) == (3, cfg.dim)
    target = UniverseDiT(cfg)
    report = load_release_state(target, state)
    assert report.unexpected == [] and report.missing == []
    assert report.skipped == ["vae.decoder.conv_in.weight"]
    assert len(report.mapped) == len(state) - 1
    for k, v in source.state_dict().items():
        assert torch.equal(target.state_dict()[k], v), k
    # a checkpoint with a key the model has no place for is refused, naming it
    with pytest.raises(ValueError, match="unexpected"):
        load_release_state(UniverseDiT(cfg), {**state, "dit.blocks.0.extra.weight": torch.zeros(1)})
    with pytest.raises(ValueError, match="trajectory_modules='release'"):
        load_release_state(UniverseDiT(wan_config(wan_root, **TINY)), state)
    # end to end: the checkpoint file on the tiny Wan folder's VAE and umT5
    path = tmp_path / "universe_release.safetensors"
    save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    m = UniverseModel.from_release(path, wan_root, device="cpu", dtype="fp32", config_overrides=TINY)
    assert m.config.steps == 3 and m.config.velocity == "wan" and m.checkpoint_sha256
    preds = m.predict(_wan_samples(), "trajectory")
    assert preds[0].trajectory.shape == (8, 3) and np.isfinite(preds[0].trajectory).all()
    joint = m.predict(_wan_samples(), "joint")
    np.testing.assert_array_equal(preds[0].trajectory, joint[0].trajectory)


def test_release_waypoint_ranges():
    # the release's norm_trajectory: x in [-1.57, 65.17] m, y in [-19.68, 22.32] m, heading in [-1.67, 1.86]
    # rad onto [-1, 1]; e.g. (31.8, 1.32, 0.095) is the middle -> (0, 0, 0)
    from vatools.plugins.universe import Universe, UniverseConfig

    m = Universe(UniverseConfig.preset("tiny-test", trajectory_modules="release"))
    mid = torch.tensor([[[-1.57 + 33.37, -19.68 + 21.0, -1.67 + 1.765]]])
    torch.testing.assert_close(m.normalise(mid, None), torch.zeros(1, 1, 3), atol=1e-6, rtol=0)
    ends = torch.tensor([[[-1.57, -19.68, -1.67], [65.17, 22.32, 1.86]]])
    torch.testing.assert_close(m.normalise(ends, None), torch.tensor([[[-1.0] * 3, [1.0] * 3]]), atol=1e-6, rtol=0)
    torch.testing.assert_close(m.denormalise(m.normalise(ends, None), None), ends)


def test_release_prompt():
    from vatools.plugins.universe.codec import release_prompt
    from vatools.schema import Sample

    s = Sample(token="t", dataset="x", scene="s", timestamp_us=0, trajectory=np.zeros((8, 3)),
               trajectory_valid=np.ones(8, bool), ego_velocity=np.array([6.0, 8.0]), command="left")
    assert release_prompt(s) == (
        "A high-quality, photorealistic dashboard camera view of autonomous driving. Based on the past 2 seconds "
        "video showing turning left with controlled steering, predict and generate the next 4 seconds of realistic "
        "driving continuation, following command: turn left. Keep temporal consistency, realistic physics, and "
        "smooth motion, moving at moderate speed. [Technical: speed 10.00m/s]")


def test_model_options_reach_from_wan_and_from_release(wan_root, tmp_path):
    # what `vatools evaluate --model universe --model-option wan_root=... --model-option release_checkpoint=...`
    # builds: the same model as the classmethods
    from vatools.plugins.universe import UniverseModel

    m = UniverseModel(wan_root=wan_root, device="cpu", dtype="fp32", steps=2, **TINY)
    assert m.config.velocity == "wan" and m.steps == 2 and m.model.codec.causal
    with pytest.raises(ValueError, match="needs wan_root"):
        UniverseModel(release_checkpoint=tmp_path / "x.safetensors")
