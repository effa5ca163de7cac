"""Arguments and output shared by several commands."""

from __future__ import annotations

import argparse
import json

from vatools.errors import ConfigError
from vatools.metrics import protocols


def add_dataset_args(p: argparse.ArgumentParser, default: str | None = "synthetic") -> None:
    """``--dataset``, ``--root``, ``--split``, the synthetic world's ``--scenes``/``--seed`` and loader options."""
    p.add_argument("--dataset", default=default,
                   help=f"registered loader name (`vatools ls loaders`; default: {default or 'none'})")
    p.add_argument("--root", default=None, help="dataset root directory")
    p.add_argument("--split", default=None,
                   help="dataset split; the synthetic benchmark defaults to 'test' (its held-out scenes), "
                        "'all' takes every scene")
    p.add_argument("--scenes", type=int, default=None, help="synthetic benchmark: number of scenes")
    p.add_argument("--seed", type=int, default=0, help="synthetic world seed / random seed (default 0)")
    p.add_argument("--metric-cache", default=None, metavar="DIR",
                   help="NAVSIM: a metric cache NAVSIM wrote (run_metric_caching.py); its tokens are scored with "
                        "NAVSIM's own PDM-Closed references and maps (same as --dataset-option metric_cache=DIR)")
    p.add_argument("--maps-root", default=None, metavar="DIR",
                   help="NAVSIM: the nuPlan maps folder ($NUPLAN_MAPS_ROOT); PDMS scenes are built from the logs and "
                        "the maps as NAVSIM's metric caching does (same as --dataset-option maps_root=DIR)")
    p.add_argument("--dataset-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a loader option, e.g. version=v1.0-trainval (nuScenes) or tokens=navtest.yaml (NAVSIM); "
                        "VALUE is read as JSON when it parses, else as a string; repeatable")


def _key_values(items, flag: str) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"{flag} expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def dataset_split(args) -> str | None:
    """The split to open: the synthetic benchmark's held-out ``test`` split unless another is named."""
    if args.dataset == "synthetic":
        return None if args.split == "all" else (args.split or "test")
    return args.split


def dataset_options(args) -> dict:
    """Loader options from ``--scenes``/``--seed`` (synthetic) and ``--dataset-option KEY=VALUE``."""
    opts = {}
    if args.dataset == "synthetic":
        opts["seed"] = args.seed
        if args.scenes is not None:
            opts["scenes"] = args.scenes
    for flag in ("metric_cache", "maps_root"):
        if getattr(args, flag, None) is not None:
            if args.dataset != "navsim":
                raise ConfigError(f"--{flag.replace('_', '-')} is a NAVSIM option; the dataset is {args.dataset!r}")
            opts[flag] = getattr(args, flag)
    opts.update(_key_values(getattr(args, "dataset_option", []), "--dataset-option"))
    return opts


def add_family_args(p: argparse.ArgumentParser) -> None:
    """The metric families to score and their options (``evaluate``, ``score`` and ``validate``)."""
    p.add_argument("--planning", default="vatools", type=lambda v: v.split(",") if "," in v else v,
                   help="planning preset(s), comma-separated, first = headline: "
                        f"{', '.join(protocols.names('planning'))}, or 'all'")
    p.add_argument("--pdms", default=protocols.default("pdms"), type=lambda v: None if v == "none" else v,
                   help=f"PDMS protocol: {', '.join(protocols.names('pdms'))}, or none; runs where the dataset "
                        "supplies PDMS scenes")
    p.add_argument("--metrics", default=None,
                   help="comma-separated metric families to score (default: every registered one that applies; "
                        "`vatools ls metric_families` lists them)")
    p.add_argument("--metric-option", action="append", default=[], metavar="FAMILY.KEY=VALUE",
                   help="an option of a metric family, e.g. video.max_samples=64; repeatable")
    p.add_argument("--video-root", default=None,
                   help="a folder the predictions file's video paths may point into (default: only the file's own "
                        "folder)")


def add_scoring_args(p: argparse.ArgumentParser) -> None:
    """The metric-family selection and options shared by ``evaluate`` and ``score``, and where runs go."""
    add_family_args(p)
    p.add_argument("--vo-backend", default="opencv", choices=("opencv", "dpvo"),
                   help="visual odometry for video-action consistency (predictions with video)")
    p.add_argument("--consistency-samples", type=int, default=None,
                   help="score consistency on an evenly spaced subset of this many samples")
    p.add_argument("--video-samples", type=int, default=None,
                   help="score FID/FVD/KID on an evenly spaced subset of this many samples")
    p.add_argument("--device", default="auto",
                   help="device of the feature extractors and of a model that takes one (auto: cuda if available)")
    p.add_argument("--executor", default="serial", choices=("serial", "local", "ray"),
                   help="where the metric shards run (same numbers on each; default serial)")
    p.add_argument("--workers", type=int, default=None, help="local/ray: worker processes (default: CPU count)")
    p.add_argument("--address", default=None, help="ray: address of an existing cluster (default: start one)")
    p.add_argument("--out", default=None, help="run directory to write (an unfinished evaluate run is resumed)")
    p.add_argument("--overwrite", action="store_true", help="replace a finished (or unfinished) run in --out")


def family_options(args) -> dict:
    """``{family: {key: value}}`` from ``--metric-option FAMILY.KEY=VALUE``."""
    out: dict[str, dict] = {}
    for key, value in _key_values(args.metric_option, "--metric-option").items():
        family, sep, option = key.partition(".")
        if not sep or not option:
            raise ConfigError(f"--metric-option expects FAMILY.KEY=VALUE, got {key!r}")
        out.setdefault(family, {})[option] = value
    return out


def scoring_kwargs(args) -> dict:
    """The keyword arguments of :func:`vatools.evaluate` / :func:`vatools.score` from :func:`add_scoring_args`."""
    return dict(out=args.out, split=dataset_split(args), root=args.root, planning=args.planning, pdms=args.pdms,
                metrics=args.metrics, family_options=family_options(args), vo_backend=args.vo_backend,
                consistency_max_samples=args.consistency_samples, video_max_samples=args.video_samples,
                device=args.device, executor=args.executor, workers=args.workers, address=args.address,
                dataset_options=dataset_options(args), overwrite=args.overwrite)


def print_summary(result) -> None:
    """Every paper table the run's metrics fill, the skipped metrics and the run directory."""
    from vatools.report import applicable_layouts
    from vatools.tables import build_table, render_table, run_label

    summary = result.summary
    runs = [(run_label(summary), summary)]
    planning = summary["protocols"].get("planning")
    if planning:
        print(f"planning protocol {planning['name']!r}: {planning['num_used']} of {planning['num_samples']} "
              "samples used")
    for layout in applicable_layouts(summary):
        print(render_table(build_table(runs, layout), "md"))
    for name, why in summary["skipped"].items():
        print(f"skipped {name}: {why}")
    for key, what in (("load_failures", "samples could not be loaded"),
                      ("missing_predictions", "dataset tokens have no prediction")):
        record = summary.get(key)
        if record:
            shown = record.get("items") or record.get("tokens") or []
            first = "; ".join(f"{i['token']}: {i['reason']}" if isinstance(i, dict) else str(i) for i in shown[:3])
            print(f"WARNING: {record['count']} {what} (not scored): {first}{' …' if record['count'] > 3 else ''}")
    if result.out_dir is not None:
        print(f"run directory: {result.out_dir}")
    else:
        print("no run directory written (pass --out DIR to keep the summary, per-sample rows and report)")


def read_runs(run_dirs) -> list[tuple[str, dict]]:
    """``(label, summary)`` of ``DIR`` or ``DIR=label`` arguments."""
    from vatools.results import read_run
    from vatools.tables import run_label

    runs = []
    for arg in run_dirs:
        path, _, label = arg.partition("=")
        summary = read_run(path).summary
        runs.append((label or run_label(summary), summary))
    return runs
