"""The UNIVERSE release's checkpoint (xiaomi-mlab/UNIVERSE, ``--full_ckpt``), read into the DiT key by key.

The release saves one safetensors file with DiffSynth's names: ``dit.*`` (a ``WanModel``: ``blocks.{i}.self_attn``,
``cross_attn``, ``norm3``, ``ffn.0/2``, ``modulation``, ``patch_embedding``, ``text_embedding``, ``time_embedding``,
``time_projection``, ``head.head``, ``head.modulation``), ``trajectory_encoder.*`` and ``trajectory_head.*``
(``trajectory_modules.py``); keys may carry a ``pipe.`` prefix, and a key without a known prefix is a ``dit.``
one (``infer_nuscenes.py::_normalize_checkpoint_keys``). Such a checkpoint needs a model with
``trajectory_modules="release"`` (the release's trajectory encoder, head and waypoint ranges) and
``velocity="wan"``. The VAE and text encoder (``vae.*``, ``text_encoder.*``) come from the Wan2.2 folder and are
reported as skipped here.

The prompt is the release's template (:func:`.codec.release_prompt`). What vatools does differently, on
purpose: the attention follows the Modality-Decoupling mask with one attention call per query group (the release
masks one concatenated call, ``use_mixed_latent_attention_mask``), so a trajectory-only rollout is exact by
construction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from .wan22 import video_out_from_wan

KNOWN_PREFIXES = ("dit.", "dit2.", "trajectory_encoder.", "trajectory_head.", "trajectory_decoder.", "text_encoder.",
                  "vae.", "image_encoder.", "prompter.", "scheduler.", "motion_controller.", "vace.",
                  "animate_adapter.", "audio_processor.")
#: pipeline parts the DiT does not hold (they load from the Wan2.2 folder)
NOT_DIT = ("text_encoder.", "vae.", "image_encoder.", "prompter.", "scheduler.")
_BLOCK = {"self_attn.q": "q", "self_attn.k": "k", "self_attn.v": "v", "self_attn.o": "o",
          "self_attn.norm_q": "norm_q", "self_attn.norm_k": "norm_k", "cross_attn.q": "cq", "cross_attn.k": "ck",
          "cross_attn.v": "cv", "cross_attn.o": "co", "cross_attn.norm_q": "norm_cq",
          "cross_attn.norm_k": "norm_ck", "norm3": "norm3", "ffn.0": "ffn.0", "ffn.2": "ffn.2"}
_TOP = {"text_embedding.0": "text_proj.0", "text_embedding.2": "text_proj.2"}
_TIME = {"time_embedding.0": "time_embedding.0", "time_embedding.2": "time_embedding.2",
         "time_projection.1": "time_projection.1"}


@dataclass
class LoadReport:
    """What a release checkpoint's keys became.

    ``mapped`` (release key -> DiT key), ``skipped`` (pipeline parts loaded elsewhere), ``unexpected`` (no place
    in this model), ``missing`` (DiT keys nothing filled).
    """

    mapped: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)
    unexpected: list = field(default_factory=list)
    missing: list = field(default_factory=list)

    def summary(self) -> str:
        """One line per kind, with counts by top-level module."""
        def count(keys):
            by: dict[str, int] = {}
            for k in keys:
                by[k.split(".", 1)[0]] = by.get(k.split(".", 1)[0], 0) + 1
            return ", ".join(f"{k}: {v}" for k, v in sorted(by.items())) or "none"
        return (f"mapped {len(self.mapped)} ({count(self.mapped)}); skipped {len(self.skipped)} "
                f"({count(self.skipped)}); unexpected {len(self.unexpected)} ({count(self.unexpected)}); "
                f"missing {len(self.missing)} ({count(self.missing)})")


def normalise_keys(state: dict) -> dict:
    """The release's key normalisation: drop ``pipe.``, and a key without a known prefix is a ``dit.`` key."""
    out = {}
    for key, value in state.items():
        k = key[5:] if key.startswith("pipe.") else key
        out[k if k.startswith(KNOWN_PREFIXES) else f"dit.{k}"] = value
    return out


def map_release_state(state: dict, cfg) -> tuple[dict, LoadReport]:
    """``(DiT state dict, report)`` of a release checkpoint's tensors (see the module docstring)."""
    p, c = cfg.patch, cfg.latent_channels
    out: dict = {}
    report = LoadReport()

    def put(src, dst, value):
        out[dst] = value
        report.mapped[src] = dst

    for key, value in normalise_keys(state).items():
        if key.startswith(NOT_DIT):
            report.skipped.append(key)
            continue
        if key.startswith(("trajectory_encoder.", "trajectory_head.")):
            put(key, key, value)
            continue
        if not key.startswith("dit."):
            report.unexpected.append(key)
            continue
        k = key[4:]
        name, _, leaf = k.rpartition(".")
        if k.startswith("blocks."):
            _, i, rest = k.split(".", 2)
            sub, _, leaf2 = rest.rpartition(".")
            if rest == "modulation":
                put(key, f"backbones.0.blocks.{i}.modulation", value)
            elif sub in _BLOCK:
                put(key, f"backbones.0.blocks.{i}.{_BLOCK[sub]}.{leaf2}", value)
            else:
                report.unexpected.append(key)
        elif name in _TOP:
            put(key, f"{_TOP[name]}.{leaf}", value)
        elif name in _TIME:
            put(key, f"backbones.0.{_TIME[name]}.{leaf}", value)
        elif k == "patch_embedding.weight":
            put(key, "video_in.weight", value.reshape(value.shape[0], -1))
        elif k == "patch_embedding.bias":
            put(key, "video_in.bias", value)
        elif k == "head.modulation":
            put(key, "video_head_mod", value)
        elif k in ("head.head.weight", "head.head.bias"):    # Wan's row order, as its unpatchify reads it
            put(key, f"video_out.{leaf}", video_out_from_wan(value, p, c))
        else:
            report.unexpected.append(key)
    return out, report


def load_release_state(dit, state: dict, *, strict: bool = True) -> LoadReport:
    """Load a release state dict into ``dit`` (built with ``trajectory_modules="release"``).

    Raises:
        ValueError: the model is not in release mode, a tensor does not fit its place, or (``strict``) a key is
            unexpected or a DiT key is left unfilled; the message carries the report.
    """
    if not getattr(dit, "release", False):
        raise ValueError("a release checkpoint needs UniverseConfig(trajectory_modules='release', velocity='wan')")
    mapped, report = map_release_state(state, dit.cfg)
    own = dit.state_dict()
    bad = [f"{k} {tuple(v.shape)} vs {tuple(own[k].shape) if k in own else 'absent'}" for k, v in mapped.items()
           if k not in own or own[k].shape != v.shape]
    if bad:
        raise ValueError(f"release tensors do not fit this UniverseConfig: {bad[:3]} ({report.summary()})")
    report.missing = sorted(set(own) - set(mapped))
    if strict and (report.unexpected or report.missing):
        raise ValueError(f"release checkpoint does not cover this model: unexpected {report.unexpected[:3]}, missing "
                         f"{report.missing[:3]} ({report.summary()})")
    with torch.no_grad():
        for k, v in mapped.items():
            own[k].copy_(v.to(own[k].dtype))
    return report


def read_release_checkpoint(path) -> dict:
    """The tensors of a release ``.safetensors`` checkpoint (nothing is executed: safetensors holds tensors only)."""
    from safetensors.torch import load_file

    path = Path(path)
    if path.suffix != ".safetensors":
        raise ValueError(f"{path}: the release ships .safetensors checkpoints")
    return load_file(str(path))
