"""``vatools score``: score a predictions file (Parquet or JSON-lines) against a dataset."""

from __future__ import annotations

from pathlib import Path

from vatools.errors import ConfigError

from ._common import add_dataset_args, add_scoring_args, dataset_options, print_summary, scoring_kwargs


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("score", help="score a predictions file (Parquet or JSON-lines)")
    p.add_argument("predictions", help="the predictions file (see `vatools validate`)")
    p.add_argument("--allow-missing", action="store_true", help="score the predicted tokens, report the others")
    p.add_argument("--label", default=None, help="the run's row label in tables (default: the file name)")
    p.add_argument("--format", default="vatools", choices=("vatools", "vad", "genad", "sparsedrive", "uniad"),
                   help="the predictions file's format: vatools' interchange (default), or a repository's "
                        "tools/test.py --out results.pkl: vad, genad, sparsedrive (with --dataset nuscenes_infos "
                        "--root THE_INFO_FILE it was computed on) or uniad (with --dataset nuscenes --root "
                        "NUSCENES_ROOT)")
    add_scoring_args(p)
    add_dataset_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.runner import score

    predictions = args.predictions
    if args.format == "uniad" and not any(o.startswith("reference=") for o in args.dataset_option or []):
        # UniAD's GT is the LiDAR origin's path: score its plans against the same point
        args.dataset_option = [*(args.dataset_option or []), "reference=lidar"]
        print("--format uniad: the GT is the LiDAR origin's path, as UniAD's (--dataset-option reference=rear_axle "
              "for the rear axle's)")
    if args.format != "vatools":
        predictions = _imported(args)
    result = score(predictions, args.dataset, allow_missing=args.allow_missing,
                   label=args.label or Path(args.predictions).stem, video_root=args.video_root,
                   **scoring_kwargs(args))
    print_summary(result)
    return 0


def _imported(args) -> dict:
    """``{token: Prediction}`` of another repository's result file, read once (``--format``)."""
    from vatools.errors import DatasetError
    from vatools.loaders.planning_results import INFO_ORDERED, read_results
    from vatools.schema import Prediction

    if args.format in INFO_ORDERED:
        from vatools.loaders.mmdet3d_info import PlanningInfoLoader

        if args.dataset != "nuscenes_infos" or args.root is None:
            raise ConfigError(f"--format {args.format} reads results against their info file: pass --dataset "
                              "nuscenes_infos --root INFO_FILE")
        poses = read_results(args.predictions, args.format,
                             infos_path=PlanningInfoLoader(args.root, split=args.split).path)
    else:
        from vatools.loaders.nuscenes import NuScenesLoader

        if args.dataset != "nuscenes" or args.root is None:
            raise ConfigError(f"--format {args.format} builds its GT from the nuScenes tables (as UniAD does): pass "
                              "--dataset nuscenes --root NUSCENES_ROOT")
        loader = NuScenesLoader(args.root, split=args.split, **dataset_options(args))
        known = set(loader.tokens())

        def lidar_yaw(token: str) -> float:
            if token not in known:
                raise DatasetError("a results entry names a sample that is not in the dataset (check --split and "
                                   "the dataset version)", path=str(args.predictions), token=token)
            return loader.lidar_to_ego_yaw(token)

        poses = read_results(args.predictions, args.format, lidar_yaw=lidar_yaw)
    return {t: Prediction(t, p, dt_s=0.5) for t, p in poses.items()}
