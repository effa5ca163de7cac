"""UNIVERSE checkpoints: safetensors with the config in the metadata, sha256-checked before loading.

Safetensors hold tensors only and never execute; the training state is read with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import json
import os
from importlib import resources
from pathlib import Path

from .config import UniverseConfig
from .model import Universe

FORMAT = "vatools-universe-1"


def file_sha256(path) -> str:
    """The sha256 of the file at ``path`` (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_checkpoint(model: Universe, path, info: dict | None = None) -> str:
    """Write ``model`` (weights, codec, text encoder) to ``path`` atomically; returns its sha256."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata={"format": FORMAT, "config": json.dumps(model.cfg.to_dict()),
                                           "info": json.dumps(info or {})})
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)      # safetensors writes 0600; give the checkpoint ordinary permissions
    tmp.replace(path)
    return file_sha256(path)


def load_checkpoint(path, sha256: str | None = None) -> tuple[Universe, dict]:
    """``(model, info)`` of a checkpoint; a given ``sha256`` must match the file."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such UNIVERSE checkpoint")
    if sha256 is not None and file_sha256(path) != sha256:
        raise ValueError(f"{path}: sha256 mismatch (expected {sha256}); refusing to load")
    with safe_open(str(path), "pt") as f:
        meta = f.metadata() or {}
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: not a vatools UNIVERSE checkpoint (format {meta.get('format')!r})")
    model = Universe(UniverseConfig.from_dict(json.loads(meta["config"])))
    missing, unexpected = model.load_state_dict(load_file(str(path)), strict=False)
    if missing or unexpected:
        raise ValueError(f"{path}: checkpoint does not fit its config (missing {missing[:3]}, unexpected "
                         f"{unexpected[:3]})")
    model.eval()
    return model, json.loads(meta.get("info", "{}"))


SHIPPED = ("demo", "demo-novid")


def shipped_checkpoint(name: str = "demo") -> tuple[Path, dict]:
    """A checkpoint shipped with vatools and its record.

    ``demo`` (UNIVERSE) or ``demo-novid`` (its ablation without video co-training), both trained on the
    synthetic benchmark's train split.
    """
    if name not in SHIPPED:
        raise ValueError(f"no shipped UNIVERSE checkpoint {name!r}; shipped: {SHIPPED}")
    folder = resources.files("vatools.plugins.universe").joinpath("checkpoints")
    record = json.loads(folder.joinpath(f"universe-{name}.json").read_text())
    return Path(str(folder.joinpath(f"universe-{name}.safetensors"))), record
