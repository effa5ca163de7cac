"""``vatools train MODEL``: train a model plugin that has a trainer (``train`` on its registered class)."""

from __future__ import annotations

import time
from pathlib import Path


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("train", help="train a model plugin (e.g. universe) on a dataset's training split")
    p.add_argument("model", help="registered model whose class has a train() method (universe)")
    p.add_argument("--config", default="demo", help="the model's preset (universe: demo, demo-novid, tiny-test, "
                                                    "tiny-balanced, wan22-5b)")
    p.add_argument("--data", default="synthetic", help="'synthetic' or a vatools folder dataset")
    p.add_argument("--split", default="train", help="the split to train on (default train)")
    p.add_argument("--scenes", type=int, default=None, help="synthetic benchmark: number of scenes")
    p.add_argument("--seed", type=int, default=0, help="synthetic world seed")
    p.add_argument("--steps", type=int, default=None, help="optimiser steps (default: the preset's)")
    p.add_argument("--batch-size", type=int, default=None, help="samples per step (default: the preset's)")
    p.add_argument("--lr", type=float, default=None, help="learning rate (default: the preset's)")
    p.add_argument("--accum", type=int, default=None, help="gradient accumulation steps")
    p.add_argument("--resume", action="store_true", help="continue from OUT/train_state.pt")
    p.add_argument("--out", default="universe-train", help="output folder (checkpoint, record, training state)")
    ablation = p.add_argument_group("UNIVERSE ablations (fields of the preset's UniverseConfig)")
    ablation.add_argument("--mask", choices=("mdvm", "full", "va_open"), default=None,
                          help="visibility mask: the Modality-Decoupling mask, full attention, or V-A open")
    ablation.add_argument("--variant", choices=("shared", "two_dit"), default=None,
                          help="one DiT for both modalities or one per modality")
    ablation.add_argument("--lambda-vid", type=float, default=None, help="video loss weight (0: no co-training)")
    ablation.add_argument("--future-frames", type=int, default=None, help="future video frames (e.g. 4, 8, 12)")
    p.add_argument("--loss-weight", choices=("uniform", "release"), default=None,
                   help="per-sample timestep weight of the loss: none (default) or the UNIVERSE release's")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.errors import ConfigError
    from vatools.registry import TrainableModel, models, open_dataset

    factory = models.get(args.model)
    if not isinstance(factory, TrainableModel):
        trainable = [n for n in models.names() if isinstance(models.get(n), TrainableModel)]
        raise ConfigError(f"model {args.model!r} has no trainer; trainable: {', '.join(trainable) or 'none'}")
    ablations = {k: v for k, v in (("mask", args.mask), ("variant", args.variant), ("lambda_vid", args.lambda_vid),
                                   ("future_frames", args.future_frames)) if v is not None}
    config = _ablated_config(args.model, args.config, ablations) if ablations else args.config   # before the data
    if args.data == "synthetic":
        options = {"seed": args.seed, **({"scenes": args.scenes} if args.scenes else {})}
        loader = open_dataset("synthetic", split=args.split, **options)
    else:
        loader = open_dataset("folder", root=args.data, split=args.split)
    samples = list(loader)
    overrides = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size), ("lr", args.lr),
                                   ("accum", args.accum), ("loss_weight", args.loss_weight)) if v is not None}
    started = time.perf_counter()
    record = factory.train(config, samples, args.out, resume=args.resume, **overrides)
    print(f"trained {args.model} {args.config!r} on {len(samples)} {args.split} samples in "
          f"{time.perf_counter() - started:.0f} s: {Path(args.out) / record['checkpoint']} "
          f"(sha256 {record['sha256'][:12]}…, final loss {record['final_loss']:.4f})")
    return 0


def _ablated_config(model: str, preset: str, ablations: dict):
    """The model's preset with the ablation fields replaced (UNIVERSE only)."""
    from vatools.errors import ConfigError

    if model != "universe":
        raise ConfigError(f"--mask/--variant/--lambda-vid/--future-frames are UNIVERSE options, not {model!r}'s")
    from vatools.plugins.universe import UniverseConfig

    try:
        return UniverseConfig.preset(preset, **ablations)
    except ValueError as exc:
        raise ConfigError(f"{preset!r} with {ablations}: {exc}") from None
