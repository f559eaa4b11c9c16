"""One recipe of ``bench/learning.py`` over several PIE training seeds: every row's mean, spread and interval.

A single learning run is one draw of PIE's training seed, and the seed moves the agent row by several points
(docs/learning_bench.md). This script reads the result JSONs of runs that differ only in ``--pie-seed`` (and in
where they wrote: ``--out``, ``--result-name``, ``--fresh``, ``--workers``), refuses any other difference in their
arguments or in the precision PIE trained in (an argument an older file does not record counts as
``bench/learning.py``'s default), and reports per row:
the value of each seed, the mean, the sample standard deviation across seeds, the range and the 95 % t-interval of
the recipe's mean - how far the recipe, not one run, is from the goal (the human's EPDMS minus 5).

The arguments do not pin the code: runs of different sessions may differ in code paths no argument switches. A
rerun of a seed is the evidence that they do not (session 33's repeat of session 20's seed-1 run matched every row).
Two files of the same seed are a rerun, not a second draw: the first is used, and the report says by how much the
others differ from it (0 when the bench reproduced itself).

    python bench/seed_spread.py bench/results/learning_bev_radius64.json \\
        bench/results/learning_bev_radius64_pie_seed1.json bench/results/learning_bev_radius64_seed2.json \\
        --out bench/results/seed_spread_bev_radius64.json
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Dict, List, Mapping, Sequence, Tuple

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from learning_recipe import recipe_differences, recipe_of, seed_of, trained_precision  # noqa: E402

SCORE_SECTIONS = ("scores", "reference_rows", "ablations")  # {row: {"EPDMS": {...}, "PDMS": {...}}}
SELECTION_KEYS = ("oracle", "head", "learned", "learned_ensemble", "learned_hc_gate", "learned_ensemble_hc_gate")
GOAL_MARGIN = 5.0  # the goal: the agent row within 5 EPDMS points of the human log replay


def rows_of(result: Mapping[str, Any], label: str) -> Dict[str, float]:
    """Every row of one learning result, in percent: ``<row>/EPDMS``, ``<row>/PDMS`` and the EPDMS sub-scores
    (``<row>/EPDMS/<name>``) of the score sections, the candidate selection's picks (``selection/<key>``,
    ``selection/learned_fit_seed_mean``), the A-Head's test accuracy and the agent head's validation recall."""
    rows: Dict[str, float] = {}
    for section in SCORE_SECTIONS:
        for name, metrics in (result.get(section) or {}).items():
            for metric in ("EPDMS", "PDMS"):
                if metric not in metrics:
                    continue
                rows[f"{name}/{metric}"] = 100 * float(metrics[metric]["score"])
                if metric == "EPDMS":
                    for sub, value in metrics[metric]["subscores"].items():
                        if value is not None:
                            rows[f"{name}/EPDMS/{sub}"] = 100 * float(value)
    selection = (result.get("candidate_selection") or {}).get(label) or {}
    rows.update({f"selection/{key}": float(selection[key]) for key in SELECTION_KEYS if key in selection})
    if "learned_fit_seeds" in selection:
        rows["selection/learned_fit_seed_mean"] = float(selection["learned_fit_seeds"]["mean"])
    head = (result.get("test") or {}).get("action_head") or {}
    if "accuracy" in head:
        rows["action_head/accuracy"] = 100 * float(head["accuracy"])
    detection = (((result.get("trajectory_fit") or {}).get("pie") or {}).get("val_logs") or {}).get("agent_detection")
    if detection and "recall" in detection:
        rows["pie/val_agent_recall"] = 100 * float(detection["recall"])
    return rows


def spread(values: Sequence[float], confidence: float = 0.95) -> Dict[str, Any]:
    """values (S,) of S >= 2 seeds, in percent -> mean, sample std (ddof 1), min, max and the t-interval of the mean
    (Student's t with S - 1 degrees of freedom: wide for few seeds, as it should be), clipped to [0, 100]."""
    from scipy.stats import t

    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = float(t.ppf(0.5 + confidence / 2, n - 1)) * std / math.sqrt(n)
    return {"values": [round(v, 2) for v in values], "mean": round(mean, 2), "std": round(std, 2),
            "min": round(min(values), 2), "max": round(max(values), 2),  # a score's interval stops at 0 and 100
            "low": round(max(mean - half, 0.0), 2), "high": round(min(mean + half, 100.0), 2),
            "confidence": confidence}


def load_runs(paths: Sequence[str], label: str) -> Tuple[Dict[int, Tuple[str, Dict[str, float]]], Dict[str, Any],
                                                           List[Dict[str, Any]], Dict[int, Any]]:
    """The runs by seed (first file of each seed), the shared recipe, the reruns compared with their first file and
    the code commit of each seed's run (``bench/code_version.py``; the arguments do not pin the code).
    Refuses a file that is not a learning result and any recipe difference, naming both files and the argument."""
    from learning import argument_defaults

    defaults = argument_defaults()
    by_seed: Dict[int, Tuple[str, Dict[str, float]]] = {}
    recipe, first, first_result, reruns, commits = None, None, None, [], {}
    for path in paths:
        try:
            result = json.loads(Path(path).read_text())
        except (OSError, ValueError) as error:
            raise SystemExit(f"{path}: not a readable JSON result ({error})")
        if "args" not in result or "scores" not in result:
            raise SystemExit(f"{path}: not a bench/learning.py result (no 'args' / 'scores')")
        if recipe is None:
            first, first_result = path, result
            recipe = {**recipe_of(result["args"], defaults), "trained_precision": trained_precision(result)}
        differing = recipe_differences(first_result, result, defaults)
        if differing:
            shown = ", ".join(f"{key}: {a!r} in {first} vs {b!r}" for key, (a, b) in differing.items())
            raise SystemExit(f"{path}: not the recipe of {first} ({shown}); only --pie-seed and the output may differ")
        seed, rows = seed_of(result["args"]), rows_of(result, label)
        if seed in by_seed:
            earlier, earlier_rows = by_seed[seed]
            shared = set(rows) & set(earlier_rows)
            reruns.append({"file": path, "rerun_of": earlier, "seed": seed, "rows_compared": len(shared),
                           "max_abs_difference": round(max((abs(rows[k] - earlier_rows[k]) for k in shared),
                                                           default=0.0), 6)})
            continue
        by_seed[seed] = (path, rows)
        commits[seed] = (result.get("code") or {}).get("commit")  # None: a result older than the record
    if len(by_seed) < 2:
        raise SystemExit(f"{', '.join(paths)}: {len(by_seed)} distinct PIE seed(s); a spread needs at least two")
    return dict(sorted(by_seed.items())), recipe, reruns, dict(sorted(commits.items()))


def evaluate(paths: Sequence[str], label: str = "t0", agent_row: str = "pie_t0_reranked/EPDMS") -> Dict[str, Any]:
    """The spread of every row that each seed's file has (rows some files lack are listed, not averaged)."""
    runs, recipe, reruns, commits = load_runs(paths, label)
    per_seed = [rows for _, rows in runs.values()]
    shared = [key for key in per_seed[0] if all(key in rows for rows in per_seed)]
    missing = sorted(set().union(*per_seed) - set(shared))
    rows = {key: spread([rows[key] for rows in per_seed]) for key in shared}
    files = {str(seed): path for seed, (path, _) in runs.items()}
    report: Dict[str, Any] = {"benchmark": "seed_spread", "files": files,
                              "seeds": list(runs), "recipe": recipe, "code_commits": commits, "label": label,
                              "reruns": reruns,
                              "rows": rows, "rows_not_in_every_file": missing}
    if agent_row in rows and "human/EPDMS" in rows:
        goal = rows["human/EPDMS"]["mean"] - GOAL_MARGIN
        agent = rows[agent_row]
        report["goal"] = {"row": agent_row, "goal_epdms": round(goal, 2),
                          "seeds_at_or_above": sum(v >= goal for v in agent["values"]),
                          "mean_minus_goal": round(agent["mean"] - goal, 2),
                          "interval_reaches_goal": agent["high"] >= goal}
    return report


def table(report: Mapping[str, Any]) -> str:
    """The headline rows (aggregates and picks, not the sub-scores) as text."""
    seeds = report["seeds"]
    lines = [f"{'row':<38}" + "".join(f"{'seed ' + str(s):>9}" for s in seeds)
             + f"{'mean':>8}{'std':>7}{'95 % of the mean':>20}"]
    for key, entry in report["rows"].items():
        if key.count("/") > 1:
            continue
        interval = f"[{entry['low']:.2f}, {entry['high']:.2f}]"
        lines.append(f"{key:<38}" + "".join(f"{v:>9.2f}" for v in entry["values"])
                     + f"{entry['mean']:>8.2f}{entry['std']:>7.2f}{interval:>20}")
    if "goal" in report:
        g = report["goal"]
        lines.append(f"goal (human - {GOAL_MARGIN:g}): {g['goal_epdms']}; {g['row']}: {g['seeds_at_or_above']} of "
                     f"{len(seeds)} seeds reach it, mean {g['mean_minus_goal']:+.2f}")
    for rerun in report["reruns"]:
        lines.append(f"rerun of seed {rerun['seed']}: {rerun['file']} vs {rerun['rerun_of']}: max difference "
                     f"{rerun['max_abs_difference']:g} over {rerun['rows_compared']} rows")
    return "\n".join(lines)


PLOTTED = (("constant_velocity/EPDMS", "constant velocity"), ("ego_status_mlp/EPDMS", "ego-status MLP"),
           ("pie/EPDMS", "PIE, paper inference (t = 8)"), ("pie_t0/EPDMS", "PIE, head's pick (t = 0)"),
           ("pdm_closed/EPDMS", "PDM-Closed (privileged)"), ("pie_t0_reranked/EPDMS", "PIE re-ranked (agent row)"),
           ("selection/learned_ensemble", "PIE, 3-fit re-ranker ensemble"), ("human/EPDMS", "human log replay"),
           ("selection/oracle", "perfect selector, 20 candidates"))


def plot(report: Mapping[str, Any], path: str) -> str:
    """PNG: per headline row (:data:`PLOTTED`, those the report has) each seed's EPDMS as a dot, the mean as a bar
    and the 95 % interval of the mean as a line, with the goal as a vertical line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [(key, name) for key, name in PLOTTED if key in report["rows"]]
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(shown) + 1.4))
    for y, (key, _) in enumerate(shown):
        entry = report["rows"][key]
        ax.plot([entry["low"], entry["high"]], [y, y], color="0.6", lw=2, zorder=1)
        ax.plot([entry["mean"]] * 2, [y - 0.3, y + 0.3], color="k", lw=2, zorder=2)
        ax.scatter(entry["values"], [y] * len(entry["values"]), s=28, color="tab:blue", zorder=3)
    if "goal" in report:
        ax.axvline(report["goal"]["goal_epdms"], color="tab:red", ls="--", lw=1.2,
                   label=f"goal: human - {GOAL_MARGIN:g} = {report['goal']['goal_epdms']:.1f}")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_yticks(range(len(shown)), [name for _, name in shown], fontsize=8)
    ax.set_xlabel("EPDMS (%), the same test scenes")
    ax.set_title(f"one recipe, PIE training seeds {', '.join(map(str, report['seeds']))}\n"
                 "dots: the seeds, bar: their mean, grey: 95 % interval of the mean", fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="+", help="bench/learning.py result JSONs of one recipe, one per PIE seed")
    parser.add_argument("--label", default="t0", help="which candidate selection's picks (t<start>)")
    parser.add_argument("--agent-row", default="pie_t0_reranked/EPDMS", help="the row held against the goal")
    parser.add_argument("--out", default=None, help="write the report JSON here")
    parser.add_argument("--png", default=None, help="write the headline rows' seeds, means and intervals as a PNG")
    args = parser.parse_args(argv)
    report = evaluate(args.results, args.label, args.agent_row)
    print(table(report))
    if args.png:
        print(f"-> {plot(report, args.png)}")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=1))
        print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
