"""The reference UNIVERSE model as a vatools plugin (registered as model ``universe``).

One diffusion transformer co-trains future video latents and ego-trajectory tokens with flow matching under
the Modality-Decoupling Visibility Mask, so trajectory-only inference drops the video branch and still gives
the joint rollout's trajectory. It uses only vatools' public plugin API (``vatools.schema``), as any
third-party model would. See :mod:`.config` (token layout, presets), :mod:`.dit` (the network),
:mod:`.model` (loss and sampler), :mod:`.train` (``vatools train universe``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from vatools.schema import Prediction, Sample

from .config import PRESETS, UniverseConfig
from .model import MODES, Universe

__all__ = ["UniverseConfig", "UniverseModel", "Universe", "PRESETS"]

DTYPES = {"fp32": torch.float32, "float32": torch.float32, "bf16": torch.bfloat16, "bfloat16": torch.bfloat16}


def resolve_device(device: str) -> torch.device:
    """``"auto"`` -> CUDA when available, else the CPU; other names as torch reads them."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


class UniverseModel:
    """The UNIVERSE model plugin.

    ``UniverseModel(config)`` builds a randomly initialised model of a config (architecture checks);
    ``UniverseModel(checkpoint=PATH)`` loads trained weights, and ``checkpoint="demo-novid"`` (or
    ``"demo"``) a checkpoint shipped with vatools; with neither, the ``demo`` checkpoint is loaded. Shipped
    checkpoints are sha256-checked. ``predict(samples, mode, steps, seed)`` follows the plugin protocol;
    the same seed gives the same predictions in any process.

    ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"auto"`` = CUDA when available) and ``dtype``
    (``"fp32"``, ``"bf16"``: the DiT's weights and activations) place the model; ``vatools evaluate --model
    universe --device cuda`` passes the CLI's device. A model trained with ``mask="full"`` refuses
    trajectory-only inference unless ``force_trajectory_only``. ``wan_root`` (and ``release_checkpoint``) build
    the model with :meth:`from_wan` (:meth:`from_release`), for ``--model-option``.
    """

    name = "universe"
    modes = MODES

    def __init__(self, config: UniverseConfig | str | None = None, *, checkpoint=None, steps: int | None = None,
                 seed: int = 0, batch_size: int = 32, device: str = "cpu", dtype: str = "fp32",
                 force_trajectory_only: bool = False, model: Universe | None = None, wan_root=None,
                 release_checkpoint=None, **overrides):
        from .checkpoint import SHIPPED, load_checkpoint, shipped_checkpoint

        if release_checkpoint is not None and wan_root is None:
            raise ValueError("release_checkpoint needs wan_root (the Wan2.2 folder with its VAE and umT5)")
        if wan_root is not None:                  # the CLI's way to from_wan / from_release
            common = dict(device=device, dtype=dtype, steps=steps, seed=seed, batch_size=batch_size,
                          force_trajectory_only=force_trajectory_only, config_overrides=overrides or None)
            built = (UniverseModel.from_release(release_checkpoint, wan_root, **common) if release_checkpoint
                     else UniverseModel.from_wan(wan_root, **common))
            self.__dict__.update(built.__dict__)
            return
        self.checkpoint_sha256 = None
        if checkpoint is None and config is None and model is None:
            checkpoint = "demo"
        if model is not None:                     # an assembled network (``from_wan``)
            self.model, self.info, self.checkpoint = model.eval(), {}, None
        elif checkpoint in SHIPPED:
            path, record = shipped_checkpoint(checkpoint)
            self.model, self.info = load_checkpoint(path, sha256=record["sha256"])
            self.checkpoint, self.checkpoint_sha256 = str(path), record["sha256"]
        elif checkpoint is not None:
            if config is not None:
                raise ValueError("pass a config or a checkpoint (which holds its config), not both")
            self.model, self.info = load_checkpoint(checkpoint)
            self.checkpoint = str(checkpoint)
        else:
            cfg = UniverseConfig.preset(config, **overrides) if isinstance(config, str) else config
            self.model, self.info, self.checkpoint = Universe(cfg).eval(), {}, None
        self.steps, self.seed, self.batch_size = steps, seed, batch_size
        self.force_trajectory_only = bool(force_trajectory_only)
        self.device, self.dtype = resolve_device(device), DTYPES.get(dtype)
        if self.dtype is None:
            raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
        self.model.to(self.device)
        self.model.dit.to(self.dtype)        # the DiT in dtype; codec, text encoder and sampler state float32
        cfg = self.model.cfg
        ablations = [text for cond, text in ((cfg.mask == "full", "w.o. mask"), (cfg.mask == "va_open", "V-A open"),
                                             (cfg.lambda_vid == 0, "w.o. video co-training"),
                                             (cfg.variant == "two_dit", "Two-DiT")) if cond]
        #: the name tables print: the paper's ablation names for variants
        self.label = "UNIVERSE" + (f" ({', '.join(ablations)})" if ablations else "")

    @classmethod
    def from_wan(cls, root, *, device: str = "auto", dtype: str = "bf16", config_overrides: dict | None = None,
                 **options) -> UniverseModel:
        """UNIVERSE assembled from a local diffusers Wan2.2-TI2V-5B folder (nothing is downloaded).

        ``root`` holds ``vae/``, ``text_encoder/``, ``tokenizer/`` and ``transformer/``: the VAE (float32) as
        the codec, umT5 (in ``dtype``) as the text encoder, and the transformer mapped onto the DiT, built and
        read in ``dtype`` (no float32 copy of the 5B weights). The DiT keeps Wan's velocity convention
        (``velocity="wan"``: the sampler converts with ``from_wan_velocity``), and the modality embeddings of
        the video tokens start at zero, so the video path computes what Wan computes; the trajectory modules
        are new (a UNIVERSE checkpoint trains them). The geometry comes from ``transformer/config.json``
        (:func:`.wan22.wan_config`, ``config_overrides`` replace fields); the preset wants 5 history frames
        (``--dataset-option history=5``).
        """
        from .wan22 import load_wan_transformer

        net, torch_dtype = _assemble(root, device, dtype, config_overrides)
        load_wan_transformer(net.dit, root, dtype=torch_dtype)
        if net.dit.modality is not None:
            with torch.no_grad():
                net.dit.modality[0].zero_()                  # C_vid and V: Wan has no modality embedding
                net.dit.modality[2].zero_()
        return cls(model=net, device=device, dtype=dtype, **options)

    @classmethod
    def from_release(cls, checkpoint, wan_root, *, device: str = "auto", dtype: str = "bf16",
                     config_overrides: dict | None = None, **options) -> UniverseModel:
        """The authors' released UNIVERSE checkpoint (``.safetensors``) on the Wan2.2 folder's VAE and umT5.

        The model takes the release's trajectory encoder, head and waypoint ranges
        (``trajectory_modules="release"``), Wan's velocity convention and the release's 3 inference steps;
        every checkpoint key must find its place (:mod:`.release`; ``self.release_report`` lists them).
        """
        from .release import load_release_state, read_release_checkpoint

        overrides = {"trajectory_modules": "release", "steps": 3, **(config_overrides or {})}
        net, _ = _assemble(wan_root, device, dtype, overrides)
        report = load_release_state(net.dit, read_release_checkpoint(checkpoint))
        model = cls(model=net, device=device, dtype=dtype, **options)
        model.checkpoint, model.release_report = str(checkpoint), report
        from .checkpoint import file_sha256
        model.checkpoint_sha256 = file_sha256(checkpoint)
        return model

    @property
    def config(self) -> UniverseConfig:
        """The model's :class:`UniverseConfig`."""
        return self.model.cfg

    @staticmethod
    def train(config: str, samples, out, *, resume: bool = False, **overrides) -> dict:
        """Train a UNIVERSE preset on ``samples`` (``vatools train universe --config PRESET``).

        See :func:`.train.train`.
        """
        from .train import train

        return train(config, samples, out, resume=resume, **overrides)

    def predict(self, samples: Sequence[Sample], mode: str = "trajectory", steps: int | None = None,
                seed: int | None = None) -> list[Prediction]:
        """Predictions of ``samples`` in ``mode`` with ``steps`` Euler steps; same seed, same output."""
        if mode not in MODES:
            raise ValueError(f"model 'universe' has no mode {mode!r}; it supports {MODES}")
        if mode == "trajectory" and self.config.mask == "full" and not self.force_trajectory_only:
            raise ValueError("this UNIVERSE model was trained with mask='full': its trajectory tokens always saw the "
                             "video tokens, so trajectory-only inference is not what it was trained for; use mode "
                             "'joint', or force it (force_trajectory_only=True, --model-option "
                             "force_trajectory_only=true)")
        steps = steps or self.steps or self.config.steps
        seed = self.seed if seed is None else seed
        out = []
        for i in range(0, len(samples), self.batch_size):
            batch = list(samples[i:i + self.batch_size])
            cond = self.model.condition(batch)
            ys = self.model.sample(cond, mode=mode, steps=steps, seed=seed)
            traj = self.model.waypoints(cond, ys["A"]) if "A" in ys else None
            video = None
            if "V" in ys:
                cams = [s.camera for s in batch]
                size = (cams[0].width, cams[0].height) if cams[0] is not None else self.config.image_hw[::-1]
                video = self.model.frames(ys["V"], size, cond)
            for j, s in enumerate(batch):
                out.append(Prediction(token=s.token, trajectory=None if traj is None else traj[j],
                                      dt_s=cond.dt_s, video=None if video is None else video[j], mode=mode,
                                      meta={"steps": steps, "seed": seed}))
        return out


def _assemble(root, device: str, dtype: str, config_overrides: dict | None):
    """A :class:`Universe` on a Wan2.2 folder's VAE and umT5, its DiT created in ``dtype`` (weights not loaded)."""
    from .wan22 import UMT5TextEncoder, Wan22Codec, wan_config

    place, torch_dtype = resolve_device(device), DTYPES.get(dtype)
    if torch_dtype is None:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {dtype!r}")
    cfg = wan_config(root, **(config_overrides or {}))
    codec = Wan22Codec(root, device=str(place), image_hw=cfg.image_hw)
    text = UMT5TextEncoder(root, text_len=cfg.text_len, device=str(place), dtype=torch_dtype)
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch_dtype)                     # the DiT is created in dtype, never in float32
    try:
        return Universe(cfg, codec=codec, text_encoder=text), torch_dtype
    finally:
        torch.set_default_dtype(previous)
