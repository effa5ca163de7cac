"""``vatools plot``: horizon curves of a run, or one sample's BEV plot and video strip."""

from __future__ import annotations

from pathlib import Path

from ._common import read_runs


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("plot", help="plots of a run: horizon curves, or a sample's BEV plot and video strip")
    p.add_argument("run", help="a run directory")
    p.add_argument("--token", default=None, help="the sample to draw (default: the horizon curves)")
    p.add_argument("--out", default=None, help="folder for the PNGs (default RUN/plots)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.io import read_predictions
    from vatools.plots import bev_plot, horizon_curves, video_strip
    from vatools.report import plot_name
    from vatools.results import PREDICTIONS, read_run
    from vatools.runner import resolve_dataset

    run_ = read_run(args.run)
    out = Path(args.out or Path(args.run) / "plots")
    written = []
    if args.token is None:
        written.append(horizon_curves(read_runs([args.run]), out / "horizon.png"))
    else:
        ds = run_.summary["dataset"]
        loader = resolve_dataset(ds["name"], split=ds.get("split"), root=ds.get("root"),
                                 **dict(ds.get("options") or {}))
        sample = loader.get(args.token)
        # videos may be the run's own frames or the dataset's (the oracle's GT video), nowhere else
        roots = [r for r in (ds.get("root"),) if r]
        preds = read_predictions(Path(args.run) / PREDICTIONS, video_roots=roots)
        row = next((r for r in run_.per_sample if r["token"] == args.token), None)
        written.append(bev_plot(sample, preds.get(args.token), row, out / plot_name(args.token)))
        if preds.get(args.token) is not None and preds[args.token].video is not None and sample.future_frames:
            written.append(video_strip(sample, preds[args.token], out / plot_name(args.token, "video")))
    for path in written:
        print(path)
    return 0
