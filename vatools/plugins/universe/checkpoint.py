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

from vatools.errors import MissingFileError, VatoolsError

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


class CheckpointError(VatoolsError):
    """A UNIVERSE checkpoint or training state that is missing, damaged, altered or does not fit its config."""


def _header(path: Path) -> tuple[dict, dict]:
    """The metadata and the tensor shapes of a safetensors file, read from its header (no tensor data)."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), "pt") as f:
            return f.metadata() or {}, {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"not a readable safetensors file ({exc})", path=str(path)) from None


def load_checkpoint(path, sha256: str | None = None) -> tuple[Universe, dict]:
    """``(model, info)`` of a checkpoint; a given ``sha256`` must match the file.

    Before anything is allocated, the config in the metadata is checked against
    :data:`~.config.BOUNDS` and the model it describes (built on PyTorch's meta device, which allocates
    nothing) against the tensor shapes in the file's header: a tiny file claiming a huge model is refused.
    """
    import torch
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise MissingFileError("no such UNIVERSE checkpoint", path=str(path))
    if sha256 is not None and file_sha256(path) != sha256:
        raise CheckpointError(f"sha256 mismatch (expected {sha256}); refusing to load", path=str(path))
    meta, shapes = _header(path)
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"not a vatools UNIVERSE checkpoint (format {meta.get('format')!r})", path=str(path))
    try:
        cfg = UniverseConfig.from_dict(json.loads(meta["config"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"its config is invalid ({exc})", path=str(path)) from None
    with torch.device("meta"):
        expected = {k: tuple(v.shape) for k, v in Universe(cfg).state_dict().items()}
    if expected != shapes:
        wrong = sorted(k for k in set(expected) | set(shapes) if expected.get(k) != shapes.get(k))
        raise CheckpointError(f"the tensors do not fit the config (e.g. {wrong[0]}: file {shapes.get(wrong[0])}, "
                              f"config {expected.get(wrong[0])}; {len(wrong)} differ)", path=str(path))
    model = Universe(cfg)
    model.load_state_dict(load_file(str(path)), strict=True)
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
