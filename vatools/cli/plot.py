"""``vatools plot``: horizon curves of one or more runs overlaid, or one sample's BEV plot and video strip."""

from __future__ import annotations

from pathlib import Path

from ._common import read_runs


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    from vatools.plots import FIGURE_FORMATS

    p = sub.add_parser("plot", help="plots of runs: horizon curves of several models overlaid, or a sample's BEV "
                                    "plot and video strip")
    p.add_argument("runs", nargs="+", metavar="RUN", help="run directories, each optionally =label (the first "
                                                            "one's plots folder receives the figures)")
    p.add_argument("--token", default=None, help="the sample to draw from the first run (default: the horizon "
                                                  "curves of all runs)")
    p.add_argument("--out", default=None, help="folder for the figures (default FIRST_RUN/plots)")
    p.add_argument("--format", default="png", choices=FIGURE_FORMATS, help="figure format (default png)")
    p.add_argument("--dpi", type=int, default=110, help="resolution of png figures (default 110)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.io import read_predictions
    from vatools.plots import bev_plot, horizon_curves, video_strip
    from vatools.report import plot_name
    from vatools.results import PREDICTIONS, check_token, read_run
    from vatools.runner import resolve_dataset

    first = args.runs[0].partition("=")[0]
    run_ = read_run(first)
    out = Path(args.out or Path(first) / "plots")
    suffix = f".{args.format}"
    written = []
    if args.token is None:
        name = "horizon" if len(args.runs) == 1 else "horizon_compare"
        written.append(horizon_curves(read_runs(args.runs), (out / name).with_suffix(suffix), dpi=args.dpi))
    else:
        check_token(run_, args.token)
        ds = run_.summary["dataset"]
        loader = resolve_dataset(ds["name"], split=ds.get("split"), root=ds.get("root"),
                                 **dict(ds.get("options") or {}))
        sample = loader.get(args.token)
        # videos may be the run's own frames or the dataset's (the oracle's GT video), nowhere else
        roots = [r for r in (ds.get("root"),) if r]
        preds = read_predictions(Path(first) / PREDICTIONS, video_roots=roots)
        row = next((r for r in run_.per_sample if r["token"] == args.token), None)
        conventions = (run_.summary.get("protocols", {}).get("planning") or {}).get("conventions")
        written.append(bev_plot(sample, preds.get(args.token), row,
                                (out / plot_name(args.token)).with_suffix(suffix), conventions=conventions,
                                dpi=args.dpi))
        if preds.get(args.token) is not None and preds[args.token].video is not None and sample.future_frames:
            written.append(video_strip(sample, preds[args.token],
                                       (out / plot_name(args.token, "video")).with_suffix(suffix), dpi=args.dpi))
    for path in written:
        print(path)
    return 0
