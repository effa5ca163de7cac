"""``vatools inputs``: write what a model may see of a dataset (no future) for models outside vatools."""

from __future__ import annotations

from ._common import add_dataset_args, dataset_options, dataset_split


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("inputs", help="write a dataset's model inputs (history frames, velocity, command, camera, "
                                      "tokens; no future) for a model outside vatools",
                       epilog="example: vatools inputs --dataset synthetic --split test --out inputs/  (then write "
                              "predictions.jsonl for inputs/tokens.txt and run vatools score)")
    add_dataset_args(p)
    p.add_argument("--out", required=True, help="the folder to write (inputs.json, inputs.parquet, tokens.txt, "
                                                "frames/)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing folder")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.loaders.inputs_folder import write_model_inputs
    from vatools.runner import resolve_dataset

    split = dataset_split(args)
    loader = resolve_dataset(args.dataset, split=split, root=args.root, **dataset_options(args))
    out = write_model_inputs((s.model_input() for s in loader), args.out, dataset=loader.name, split=split,
                             overwrite=args.overwrite)
    print(f"wrote the model inputs of {len(loader)} samples ({loader.name}, split {split or 'all'}) to {out}; "
          f"predict {out / 'tokens.txt'} and run `vatools score`")
    return 0
