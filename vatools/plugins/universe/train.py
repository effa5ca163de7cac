"""Training: ``vatools train universe --config PRESET`` (flow matching, AdamW, warm-up, EMA, resumable).

Recipe (paper defaults; a preset may change them, see :data:`TRAIN_PRESETS`): AdamW lr 1e-4, weight decay
0.01, linear warm-up from 1e-3 of the base rate over ``warmup_steps`` then constant, EMA 0.999 of the weights
with the usual warm-up ``min(0.999, (1 + step) / (10 + step))`` (the EMA weights are what the checkpoint
stores), gradient accumulation, bf16 autocast where the device has it (CUDA; ``bf16=True`` forces it on CPU).
The codec's PCA basis is fitted first on training frames. Every
``save_every`` steps the training state (model, EMA, optimiser, schedule, step, RNG) goes to
``train_state.pt``, from which ``resume=True`` continues; it is loaded with ``weights_only=True``.
"""

from __future__ import annotations

import copy
import json
import logging
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from vatools.schema import load_frame

from .checkpoint import save_checkpoint
from .config import UniverseConfig
from .model import Universe

log = logging.getLogger("vatools.universe")


@dataclass(frozen=True)
class TrainConfig:
    """The optimiser, schedule, EMA and checkpointing settings of a training run."""
    steps: int = 1000
    batch_size: int = 16
    lr: float = 1e-4
    weight_decay: float = 0.01
    warmup_steps: int = 1000
    warmup_start: float = 1e-3
    accum: int = 1
    ema: float = 0.999
    seed: int = 0
    save_every: int = 200
    codec_frames: int = 256
    loss_weight: str = "uniform"      # or "release": the release's bell-shaped timestep weight


#: per model preset; the paper's recipe unless a preset needs another to train in minutes on a CPU
TRAIN_PRESETS = {
    "tiny-test": TrainConfig(),
    "tiny-balanced": TrainConfig(),
    "wan22-5b": TrainConfig(batch_size=1, accum=8, warmup_steps=1000),
    "demo": TrainConfig(steps=700, batch_size=32, lr=1e-3, warmup_steps=100),
    "demo-novid": TrainConfig(steps=700, batch_size=32, lr=1e-3, warmup_steps=100),
}


def _progress(iterable, **kw):
    return tqdm(iterable, disable=not sys.stderr.isatty(), file=sys.stderr, **kw)


class _Data:
    """All training tensors, encoded once (frames -> latents)."""

    def __init__(self, model: Universe, samples, chunk: int = 64):
        hist, vel, cv, y0, valid, fut, texts = [], [], [], [], [], [], []
        for i in _progress(range(0, len(samples), chunk), desc="encode", unit="chunk"):
            batch = samples[i:i + chunk]
            cond = model.condition(batch)
            a, v, f = model.targets(batch, cond)
            hist.append(cond.hist), vel.append(cond.velocity), cv.append(cond.cv), y0.append(a), valid.append(v)
            texts += cond.texts
            if f is not None:
                fut.append(f)
        self.hist, self.vel, self.cv = torch.cat(hist), torch.cat(vel), torch.cat(cv)
        self.y0, self.valid = torch.cat(y0), torch.cat(valid)
        self.fut = torch.cat(fut) if fut else None
        self.texts, self.tokens = texts, [s.token for s in samples]

    def batch(self, idx):
        from .model import Conditioning
        cond = Conditioning([self.tokens[i] for i in idx], self.hist[idx], self.vel[idx],
                            [self.texts[i] for i in idx], self.cv[idx], 0.5)
        return cond, self.y0[idx], self.valid[idx], None if self.fut is None else self.fut[idx]


def fit_codec(model: Universe, samples, n_frames: int, seed: int) -> None:
    """Fit the codec's PCA basis to ``n_frames`` frames drawn from ``samples``."""
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(samples), size=min(n_frames, len(samples)), replace=False)
    frames = np.stack([load_frame(samples[i].history_frames[-1]) for i in sorted(picks)])
    model.codec.fit(frames)


TRAIN_STATE_KEYS = ("model", "ema", "optimizer", "scheduler", "generator", "step")


def load_train_state(path: Path) -> dict:
    """A training state written by :func:`train`, checked for its keys and types before use.

    It is loaded with ``weights_only=True``: tensors and plain containers only, nothing executes.
    """
    from .checkpoint import CheckpointError

    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:   # torch raises UnpicklingError, RuntimeError or EOFError for a bad file
        raise CheckpointError(f"not a loadable training state ({type(exc).__name__}: {str(exc)[:200]})",
                              path=str(path)) from None
    missing = [k for k in TRAIN_STATE_KEYS if not isinstance(state, dict) or k not in state]
    if missing:
        raise CheckpointError(f"the training state lacks {missing}", path=str(path))
    if not all(isinstance(state[k], dict) for k in ("model", "ema", "optimizer", "scheduler")) or \
            not isinstance(state["generator"], torch.Tensor) or isinstance(state["step"], bool) or \
            not isinstance(state["step"], int):
        raise CheckpointError("the training state's entries have the wrong types", path=str(path))
    return state


def train(model_config: UniverseConfig | str, samples, out, *, train_config: TrainConfig | None = None,
          resume: bool = False, bf16: bool | None = None, device: str = "cpu", **overrides) -> dict:
    """Train a UNIVERSE model on ``samples``; writes ``out/<name>.safetensors`` (EMA weights) and its record."""
    cfg = UniverseConfig.preset(model_config) if isinstance(model_config, str) else model_config
    tc = replace(train_config or TRAIN_PRESETS.get(cfg.name, TrainConfig()), **overrides)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(tc.seed)
    model = Universe(cfg).to(device)
    state_path = out / "train_state.pt"
    started = time.perf_counter()
    if resume and state_path.exists():
        state = load_train_state(state_path)
        model.load_state_dict(state["model"])
    else:
        state = None
        fit_codec(model, samples, tc.codec_frames, tc.seed)
    data = _Data(model, samples)
    ema = copy.deepcopy(model).requires_grad_(False)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=tc.lr,
                            weight_decay=tc.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, tc.warmup_start + (1 - tc.warmup_start) * s / max(1, tc.warmup_steps)))
    gen = torch.Generator().manual_seed(tc.seed)
    start = 0
    if state is not None:
        ema.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["generator"])
        start = int(state["step"])
        log.info("resuming from step %d", start)
    use_bf16 = (device.startswith("cuda") and torch.cuda.is_bf16_supported()) if bf16 is None else bf16
    n = len(data.tokens)
    losses = []
    bar = _progress(range(start, tc.steps), desc=f"train {cfg.name}", unit="step", initial=start, total=tc.steps)
    model.train()
    for step in bar:
        opt.zero_grad(set_to_none=True)
        for _ in range(tc.accum):
            idx = torch.randint(0, n, (tc.batch_size,), generator=gen)
            cond, y0, valid, fut = data.batch(idx)
            with torch.autocast(device.split(":")[0], dtype=torch.bfloat16, enabled=use_bf16):
                parts = model.loss(cond, y0, valid, fut, generator=gen, loss_weight=tc.loss_weight)
            (parts["loss"] / tc.accum).backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        with torch.no_grad():
            # EMA with the usual warm-up, so a short run's average is not half its random init
            decay = min(tc.ema, (1 + step) / (10 + step))
            for pe, pm in zip(ema.parameters(), model.parameters(), strict=True):
                pe.lerp_(pm, 1 - decay)
            for be, bm in zip(ema.buffers(), model.buffers(), strict=True):
                be.copy_(bm)
        losses.append(float(parts["loss"].detach()))
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.4f}", l_act=f"{float(parts['l_act']):.4f}")
        if (step + 1) % tc.save_every == 0 or step + 1 == tc.steps:
            _save_state(state_path, model, ema, opt, sched, gen, step + 1)
    wall = time.perf_counter() - started
    info = {"preset": cfg.name, "train": asdict(tc), "samples": n, "wall_s": round(wall, 1),
            "final_loss": float(np.mean(losses[-50:])) if losses else None, "torch": torch.__version__}
    ckpt = out / f"universe-{cfg.name}.safetensors"
    sha = save_checkpoint(ema.eval(), ckpt, info)
    record = {"checkpoint": ckpt.name, "sha256": sha, **info}
    (out / f"universe-{cfg.name}.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


def _save_state(path: Path, model, ema, opt, sched, gen, step: int) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "ema": ema.state_dict(), "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(), "generator": gen.get_state(), "step": step}, tmp)
    tmp.replace(path)
