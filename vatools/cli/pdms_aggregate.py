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


#: what a layout's rows are checked against, and which summary row its means are compared with
CHECKS = {"v1": ("NC*DAC*(5EP+5TTC+2C)/12", "average", ""),
          "v2_one_stage": ("NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC[+2EC])/(14|16)", "average_all_frames", ""),
          "v2_two_stage": ("NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC[+2EC])/(14|16)", "extended_pdm_score_stage_one",
                           "; stage two and combined need the split's mapping and weights, which the CSV does not "
                           "hold")}


def run(args) -> int:
    """Run the subcommand with the parsed ``args``; returns the exit code."""
    from vatools.metrics.pdms.navsim_csv import csv_layout, reaggregate, reaggregate_v2
    from vatools.tables import markdown_table

    layout = csv_layout(args.csv)
    out = (reaggregate if layout == "v1" else reaggregate_v2)(args.csv, allow_missing=args.allow_missing)
    formula, summary_row, caveat = CHECKS[layout]
    if args.json:
        print(json.dumps({"layout": layout, **{k: v for k, v in out.items() if k != "average_row"}}, indent=2,
                         default=str))
    else:
        print(f"{args.csv}: NAVSIM {layout.replace('_', ' ')}, {out['n_scored']} scored, {out['n_failed']} failed "
              "(excluded)")
        print(markdown_table(["column", "mean"], [[k, v] for k, v in out["metrics"].items()], digits=6))
        for token, score in out.get("summary_scores", {}).items():
            print(f"{token}: score {score:.6f} (as written)")
    if out["score_formula_violations"]:
        print(f"rows whose score != {formula}: {out['score_formula_violations'][:10]}", file=sys.stderr)
    if not out["has_average_row"]:
        print(f"the file has no '{summary_row}' row to check", file=sys.stderr)
    elif out["average_mismatch"]:
        print(f"the file's {summary_row} row disagrees with its rows: {out['average_mismatch']}", file=sys.stderr)
        return 1
    else:
        print(f"the file's {summary_row} row matches the re-aggregation{caveat}")
    return 1 if out["score_formula_violations"] else 0
