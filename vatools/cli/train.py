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
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.errors import ConfigError
    from vatools.registry import TrainableModel, models, open_dataset

    factory = models.get(args.model)
    if not isinstance(factory, TrainableModel):
        trainable = [n for n in models.names() if isinstance(models.get(n), TrainableModel)]
        raise ConfigError(f"model {args.model!r} has no trainer; trainable: {', '.join(trainable) or 'none'}")
    if args.data == "synthetic":
        options = {"seed": args.seed, **({"scenes": args.scenes} if args.scenes else {})}
        loader = open_dataset("synthetic", split=args.split, **options)
    else:
        loader = open_dataset("folder", root=args.data, split=args.split)
    samples = list(loader)
    overrides = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size), ("lr", args.lr),
                                   ("accum", args.accum)) if v is not None}
    started = time.perf_counter()
    record = factory.train(args.config, samples, args.out, resume=args.resume, **overrides)
    print(f"trained {args.model} {args.config!r} on {len(samples)} {args.split} samples in "
          f"{time.perf_counter() - started:.0f} s: {Path(args.out) / record['checkpoint']} "
          f"(sha256 {record['sha256'][:12]}…, final loss {record['final_loss']:.4f})")
    return 0
