"""``vatools pdms-aggregate``: re-aggregate a NAVSIM PDMS CSV (v1, v2 one-stage or two-stage) and check it."""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    """Register the subcommand on ``sub`` (the subparsers of :func:`vatools.cli.build_parser`)."""
    p = sub.add_parser("pdms-aggregate", help="re-aggregate a NAVSIM PDMS CSV (v1 or v2 EPDMS, one- or two-stage) "
                                              "and check its rows and summary rows")
    p.add_argument("csv", help="a CSV written by NAVSIM's run_pdm_score (or by vatools)")
    p.add_argument("--allow-missing", action="store_true",
                   help="exclude failed scenes (valid=False) from the means, as NAVSIM does, instead of failing")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.metrics.pdms.navsim_csv import csv_layout, reaggregate, reaggregate_v2
    from vatools.tables import markdown_table

    layout = csv_layout(args.csv)
    if layout != "v1":
        return _run_v2(args, reaggregate_v2(args.csv, allow_missing=args.allow_missing))
    out = reaggregate(args.csv, allow_missing=args.allow_missing)
    if args.json:
        print(json.dumps({k: v for k, v in out.items() if k != "average_row"}, indent=2))
    else:
        print(f"{args.csv}: {out['n_scored']} scored, {out['n_failed']} failed (excluded)")
        print(markdown_table(["column", "mean"], [[k, v] for k, v in out["metrics"].items()], digits=6))
    if out["score_formula_violations"]:
        print(f"rows whose score != NC*DAC*(5EP+5TTC+2C)/12: {out['score_formula_violations'][:10]}", file=sys.stderr)
    if not out["has_average_row"]:
        print("the file has no 'average' row to check", file=sys.stderr)
    elif out["average_mismatch"]:
        print(f"the file's average row disagrees with its rows: {out['average_mismatch']}", file=sys.stderr)
        return 1
    else:
        print("the file's average row matches the re-aggregation")
    return 1 if out["score_formula_violations"] else 0


def _run_v2(args, out: dict) -> int:
    from vatools.tables import markdown_table

    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        print(f"{args.csv}: NAVSIM {out['layout'].replace('_', ' ')}, {out['n_scored']} scored, {out['n_failed']} "
              "failed (excluded)")
        print(markdown_table(["column", "mean"], [[k, v] for k, v in out["metrics"].items()], digits=6))
        for token, score in out["summary_scores"].items():
            print(f"{token}: score {score:.6f} (as written)")
    if out["score_formula_violations"]:
        print(f"rows whose score != NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC[+2EC])/(14|16): "
              f"{out['score_formula_violations'][:10]}", file=sys.stderr)
    if not out["has_average_row"]:
        print("the file has no summary row to check", file=sys.stderr)
    elif out["average_mismatch"]:
        print(f"the file's summary row disagrees with its rows: {out['average_mismatch']}", file=sys.stderr)
        return 1
    else:
        which = "average_all_frames" if out["layout"] == "v2_one_stage" else "extended_pdm_score_stage_one"
        print(f"the file's {which} row matches the re-aggregation"
              + ("" if out["layout"] == "v2_one_stage" else "; stage two and combined need the split's mapping and "
                 "weights, which the CSV does not hold"))
    return 1 if out["score_formula_violations"] else 0
