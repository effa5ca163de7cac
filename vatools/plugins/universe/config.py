"""``UniverseConfig``: the geometry, variant and sampling settings of a UNIVERSE model, with named presets.

Token layout (always in this order; positions come from absolute latent-frame indices, never from the sequence
index): ``C`` = the clean history video latents (``hist_latent_frames`` x tokens per latent frame) and one
ego-velocity token, ``V`` = the noisy future video latents (``fut_latent_frames`` x tokens per latent frame),
``A`` = ``traj_points`` noisy future waypoints (x, y, yaw). A latent frame of ``latent_hw`` is cut into
``patch`` x ``patch`` patches, one token each.

Presets: ``tiny-test`` (CI: d 256, 81/80/8 tokens), ``tiny-balanced`` (d 768, 209/208/8 tokens: the 5B
model's attention-vs-linear balance, for the speed ratios), ``wan22-5b`` (the real Wan2.2-TI2V-5B geometry,
781/780/8 tokens) and ``demo`` (the small model shipped as the demo checkpoint, trained on the synthetic
benchmark in minutes on CPU) with its ``demo-novid`` ablation (``lambda_vid = 0``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

MASKS = ("mdvm", "va_open", "full")
VARIANTS = ("shared", "two_dit")
#: what the network predicts: the paper's ``v = y0 - eps``, or Wan's ``eps - x0`` (a Wan-initialised DiT)
VELOCITIES = ("paper", "wan")
#: the trajectory-side modules and waypoint normalisation: vatools' own, or the UNIVERSE release's
TRAJECTORY_MODULES = ("vatools", "release")
#: the largest value each size field may take (the Wan2.2-5B geometry is well inside): a config from a file
#: is checked against these before anything is allocated
BOUNDS = {"dim": 8192, "heads": 128, "layers": 128, "ffn": 65536, "latent_channels": 256, "patch": 16,
          "hist_latent_frames": 64, "fut_latent_frames": 64, "traj_points": 256, "text_len": 4096, "text_dim": 8192,
          "history_frames": 256, "future_frames": 256, "steps": 1000, "freq_dim": 8192}
MAX_IMAGE_SIDE = 4096


@dataclass(frozen=True)
class UniverseConfig:
    """The geometry, token layout, mask variant and sampler settings of a UNIVERSE model."""
    name: str = "tiny-test"
    dim: int = 256
    heads: int = 8
    layers: int = 4
    ffn: int = 1152
    latent_channels: int = 8
    latent_hw: tuple[int, int] = (10, 16)
    patch: int = 2
    hist_latent_frames: int = 2
    fut_latent_frames: int = 2
    traj_points: int = 8
    text_len: int = 16
    text_dim: int = 64
    image_hw: tuple[int, int] = (160, 256)   # what the built-in codec encodes (16 pixels per latent cell)
    history_frames: int = 4                   # pixel frames in, averaged into hist_latent_frames
    future_frames: int = 8                    # pixel frames out, from fut_latent_frames
    mask: str = "mdvm"
    variant: str = "shared"
    lambda_vid: float = 1.0
    steps: int = 2
    shift: float = 5.0
    clamp_trajectory: bool = False
    velocity: str = "paper"
    trajectory_modules: str = "vatools"
    # trajectory tokens are waypoints relative to a constant-velocity rollout, divided by these scales
    traj_scale: tuple[float, float, float] = (4.0, 2.0, 0.3)
    freq_dim: int = 256
    eps: float = 1e-6

    def __post_init__(self):
        for name, limit in BOUNDS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= limit:
                raise ValueError(f"UniverseConfig.{name} must be an integer in [1, {limit}], got {value!r}")
        for name, limit in (("latent_hw", MAX_IMAGE_SIDE // 8), ("image_hw", MAX_IMAGE_SIDE)):
            value = getattr(self, name)
            if not (len(value) == 2 and all(isinstance(v, int) and 1 <= v <= limit for v in value)):
                raise ValueError(f"UniverseConfig.{name} must be two integers in [1, {limit}], got {value!r}")
        if self.mask not in MASKS:
            raise ValueError(f"mask must be one of {MASKS}, got {self.mask!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.velocity not in VELOCITIES:
            raise ValueError(f"velocity must be one of {VELOCITIES}, got {self.velocity!r}")
        if self.trajectory_modules not in TRAJECTORY_MODULES:
            raise ValueError(f"trajectory_modules must be one of {TRAJECTORY_MODULES}, got {self.trajectory_modules!r}")
        if self.dim % self.heads:
            raise ValueError(f"dim {self.dim} is not a multiple of heads {self.heads}")
        if self.future_frames % self.fut_latent_frames:      # each latent frame decodes to the same frame count
            raise ValueError(f"future_frames {self.future_frames} is not a multiple of fut_latent_frames "
                             f"{self.fut_latent_frames}")
        h, w = self.latent_hw
        if h % self.patch or w % self.patch:
            raise ValueError(f"latent_hw {self.latent_hw} is not a multiple of the patch {self.patch}")
        if (self.dim // self.heads) % 2:
            raise ValueError("head_dim must be even (rotary embeddings)")

    @property
    def head_dim(self) -> int:
        """Attention head width (``dim / heads``)."""
        return self.dim // self.heads

    @property
    def grid(self) -> tuple[int, int]:
        """Latent patch grid ``(rows, columns)`` of one frame."""
        return self.latent_hw[0] // self.patch, self.latent_hw[1] // self.patch

    @property
    def tokens_per_frame(self) -> int:
        """Video tokens per latent frame."""
        return self.grid[0] * self.grid[1]

    @property
    def token_counts(self) -> dict[str, int]:
        """Token counts per group: ``C`` (context), ``V`` (video), ``A`` (action)."""
        return {"C": self.hist_latent_frames * self.tokens_per_frame + 1,
                "V": self.fut_latent_frames * self.tokens_per_frame, "A": self.traj_points}

    def to_dict(self) -> dict:
        """Every field as JSON-safe values (stored in checkpoints)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> UniverseConfig:
        """A config from :meth:`to_dict`'s record."""
        fields = {f.name for f in dataclasses.fields(cls)}
        d = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in fields}
        return cls(**d)

    @classmethod
    def preset(cls, name: str, **overrides) -> UniverseConfig:
        """A named preset (:data:`PRESETS`), optionally with fields overridden."""
        if name not in PRESETS:
            raise ValueError(f"unknown UNIVERSE preset {name!r}; expected one of {tuple(PRESETS)}")
        return dataclasses.replace(PRESETS[name], **overrides)


PRESETS = {
    "tiny-test": UniverseConfig(),
    "tiny-balanced": UniverseConfig(name="tiny-balanced", dim=768, heads=6, layers=4, ffn=3584, latent_channels=48,
                                    latent_hw=(16, 26), text_len=64, text_dim=256, image_hw=(256, 416)),
    "wan22-5b": UniverseConfig(name="wan22-5b", dim=3072, heads=24, layers=30, ffn=14336, latent_channels=48,
                               latent_hw=(30, 52), text_len=512, text_dim=4096, image_hw=(480, 832),
                               history_frames=5, steps=2),
    "demo": UniverseConfig(name="demo", dim=128, heads=4, layers=3, ffn=512, latent_channels=8, latent_hw=(8, 14),
                           text_len=8, text_dim=32, image_hw=(128, 224)),
}
# the "w.o. video co-training" ablation of the demo model: the same network trained without video tokens
PRESETS["demo-novid"] = dataclasses.replace(PRESETS["demo"], name="demo-novid", lambda_vid=0.0)
