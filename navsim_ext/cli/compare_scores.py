"""Is agent A better than agent B? Paired differences of two scored runs, per metric, with a bootstrap interval.

Example::

    python -m navsim_ext.cli.compare_scores runs/score_pie_v2 runs/score_ego_status_mlp_v2
    python -m navsim_ext.cli.compare_scores a.csv b.csv --metrics score,ego_progress --json a_vs_b.json

A and B are per-token score CSVs (ours or the official ``run_pdm_score.py``'s) or evaluation folders (the newest
CSV in each). Only the valid tokens scored in both count; every metric both files have is compared, EPDMS / PDMS
(``score``) first. The interval resamples the test scenes (BCa, :mod:`navsim_ext.evaluation.compare`): it is the
noise of the scene choice, not of training.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Optional


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m navsim_ext.cli.compare_scores", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="per-token CSV or evaluation folder of agent A")
    p.add_argument("b", help="per-token CSV or evaluation folder of agent B")
    p.add_argument("--metrics", default="", help="comma-separated columns (default: every score column of both)")
    p.add_argument("--confidence", type=float, default=0.95, help="interval level in (0, 1)")
    p.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed (same seed, same interval)")
    p.add_argument("--json", default="", help="also write the comparison to this JSON file")
    return p


def format_comparison(result: Dict[str, Any]) -> str:
    """The table :func:`main` prints: per metric A, B (percent), A - B and its interval (points), scenes."""
    level = f"{100 * result['confidence']:g} %"
    lines = [f"A: {result['a']} ({result['tokens_a']} valid tokens)",
             f"B: {result['b']} ({result['tokens_b']} valid tokens)",
             f"paired on {result['shared_tokens']} tokens ({result['only_a']} only in A, {result['only_b']} only in B)",
             f"{'metric':<32} {'A':>6} {'B':>6} {'A - B':>7}  {level + ' interval':<18} scenes"]
    for metric, entry in result["metrics"].items():
        gap = entry["difference"]
        a = "-" if entry["a"] is None else f"{entry['a']:.1f}"
        b = "-" if entry["b"] is None else f"{entry['b']:.1f}"
        if gap is None:
            lines.append(f"{metric:<32} {a:>6} {b:>6} {'-':>7}  {'-':<18} {entry['scenes']}")
        else:
            interval = f"[{gap['low']:+.1f}, {gap['high']:+.1f}]"
            lines.append(f"{metric:<32} {a:>6} {b:>6} {gap['mean_difference']:>+7.1f}  {interval:<18} "
                         f"{entry['scenes']}")
    causes = result.get("by_cause")
    if causes:
        lines += ["", "A - B by the first multiplicative metric A fails (points add up to the score's A - B):",
                  f"{'A fails':<32} {'A':>6} {'B':>6} {'points':>7}  scenes"]
        for cause, entry in causes.items():
            lines.append(f"{cause:<32} {entry['a']:>6.1f} {entry['b']:>6.1f} {entry['points']:>+7.2f}  {entry['scenes']}")
        for metric, (a, b) in causes.get("none", {}).get("subscores", {}).items():
            lines.append(f"  fails none, {metric:<28} {a:>6.1f} {b:>6.1f}")
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    from navsim_ext.evaluation.compare import compare_score_tables

    if args.resamples < 1:
        raise SystemExit(f"--resamples must be >= 1, got {args.resamples}")
    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()] or None
    try:
        result = compare_score_tables(args.a, args.b, metrics, args.confidence, args.resamples, args.seed)
    except (FileNotFoundError, ValueError) as err:
        print(f"compare_scores: {err}", file=sys.stderr)
        return 2
    print(format_comparison(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
