"""Report helpers of ``bench/learning.py``: the score table, per-token scores, the breakdown by scene kind, paired
differences between rows and the learning-curve report (kept apart so the bench script stays one screenful per step)."""
from __future__ import annotations

from typing import Any, Dict


def table(scores: Dict[str, Any]) -> str:
    """EPDMS and PDMS blocks: one row per agent, the aggregate then every sub-score, in percent."""
    lines = []
    for metric in ("EPDMS", "PDMS"):
        keys = list(next(iter(scores.values()))[metric]["subscores"])
        lines.append(f"{metric:<18}" + "".join(f"{k[:10]:>11}" for k in ["score"] + keys))
        for name, values in scores.items():
            row = [values[metric]["score"]] + [values[metric]["subscores"][k] for k in keys]
            lines.append(f"{name:<18}" + "".join(f"{100 * float(v):>11.2f}" if v is not None and v == v else f"{'-':>11}"
                                                   for v in row))
    return "\n".join(lines)


def curve_report(cfg, curve: Dict[str, Any], baselines: Dict[str, Any], tokens) -> str:
    """Paired differences to the final weights (``tokens``: per-token scores of every row, :func:`token_scores`),
    the PNG (baselines as lines) and the text table of ``curve``."""
    from pie_agent.learning_curve import add_differences_to_final, curve_table, plot_learning_curve

    add_differences_to_final(curve["points"], {row: {token: values["score"] for token, values in per_token.items()}
                                               for row, per_token in tokens.items()}, seed=cfg.seed)
    shown = [n for n in ("ego_status_mlp", "constant_velocity", "pdm_closed", "human") if n in baselines]
    curve["png"] = plot_learning_curve(curve["points"], {n: baselines[n]["EPDMS"]["score"] for n in shown},
                                       str(cfg.work / "learning_curve.png"))
    return f"learning curve (PNG {curve['png']}):\n{curve_table(curve['points'])}"


def token_scores(cfg, agents) -> Dict[str, Dict[str, Dict[str, float]]]:
    """``{agent: {token: {metric: value}}}`` of every row's v2 (EPDMS) per-token CSV, read once for both uses below."""
    from navsim_ext.synthetic.scene_breakdown import read_token_scores

    return {name: read_token_scores(cfg.work / f"score_{name}_v2", metrics=None) for name in agents}


def gap_to_human_by_cause(scores) -> Dict[str, Any]:
    """Every row's EPDMS minus the human's, split by the first multiplicative metric the row fails in each scene
    (:func:`navsim_ext.evaluation.compare.gap_by_cause`): does it lose by crashing or by driving slowly?"""
    from navsim_ext.evaluation.compare import gap_by_cause

    human = scores.get("human")
    if human is None:
        return {}
    return {row: gap_by_cause(per_token, human, sorted(set(per_token) & set(human)))
            for row, per_token in scores.items() if row != "human"}


def cause_table(by_cause: Dict[str, Any]) -> str:
    """One line per row: the points of its gap to the human under each cause (NC, DAC, DDC, TLC, none)."""
    short = {"no_at_fault_collisions": "NC", "drivable_area_compliance": "DAC", "driving_direction_compliance": "DDC",
             "traffic_light_compliance": "TLC", "none": "none"}
    return "\n".join(f"{row:<28} " + "  ".join(f"{short.get(c, c)} {g['points']:+.2f} ({g['scenes']})"
                                              for c, g in causes.items())
                     for row, causes in by_cause.items() if causes)


def scene_breakdown(cfg, scores):
    """Mean EPDMS, NC, DAC and HC (v2 runs) of every agent row per scene label of the test split, and per scene
    kind (site, ego manoeuvre) with the points of each agent's EPDMS gap to the human that each kind accounts for."""
    from navsim_ext.synthetic.scene_breakdown import read_scene_kinds, read_scene_labels, scores_by_label

    return (scores_by_label(read_scene_labels(cfg.root), scores),
            scores_by_label(read_scene_kinds(cfg.root), scores, reference="human", with_none=False))


def scene_reports(cfg, scores) -> tuple:
    """Every row's per-scene reports, printed and returned: EPDMS by scene label and by scene kind (with each kind's
    points of the gap to the human), :func:`gap_to_human_by_cause` and :func:`paired_differences`."""
    from navsim_ext.synthetic.scene_breakdown import label_table

    by_label, by_kind = scene_breakdown(cfg, scores)
    print(f"EPDMS by scene label (metadata/scenes.csv; a scene may carry several):\n{label_table(by_label)}")
    print(f"EPDMS by scene kind:\n{label_table(by_kind)}")
    print(f"points of the EPDMS gap to the human, by scene kind:\n{label_table(by_kind, 'gap_points')}")
    by_cause = gap_to_human_by_cause(scores)
    print(f"points of the EPDMS gap to the human, by the first multiplicative metric failed (scenes):\n"
          f"{cause_table(by_cause)}")
    differences = paired_differences(scores, seed=cfg.seed)
    for pair, gap in differences.items():
        print(f"EPDMS {pair:<36} {gap['mean_difference']:+6.1f} points, 95 % interval [{gap['low']:+.1f}, "
              f"{gap['high']:+.1f}] over {gap['scenes']} scenes (paired bootstrap)")
    return by_label, by_kind, by_cause, differences


def paired_differences(scores, seed: int, baselines=("ego_status_mlp", "constant_velocity")) -> Dict[str, Any]:
    """EPDMS of every PIE row minus each baseline (and the EMA row minus its raw weights, a drivable-checked or re-ranked
    row minus the same row as the head picks), per test scene, with a 95 % paired-bootstrap interval in points: how much of a gap the
    choice of the test scenes alone could make (the noise of training - another seed of the same recipe - is not
    included)."""
    from navsim_ext.evaluation.compare import paired_score_difference

    epdms = {name: {token: values["score"] for token, values in per_token.items()} for name, per_token in scores.items()}
    pairs = [(row, base) for row in epdms if row.startswith("pie") for base in baselines if base in epdms]
    if "pie_raw" in epdms:
        pairs.append(("pie", "pie_raw"))
    pairs += [(row, row.rsplit("_", 1)[0]) for row in epdms if row.endswith(("_drivable", "_reranked"))]  # vs plain
    pairs += [(row, row[:-len("_hc_gate")]) for row in epdms if row.endswith("_hc_gate")]  # vs the ungated re-ranker
    return {f"{row} - {base}": paired_score_difference(epdms[row], epdms[base], seed=seed) for row, base in pairs}


def selection_differences(cfg, selection: Dict[str, Any]) -> None:
    """Adds ``<pick>_minus_head`` for each learned pick and the oracle (EPDMS points, 95 % paired-bootstrap interval
    over the test scenes) and the paired effect of one change on the same candidates (``learned_minus_learned_without_
    motion`` / ``_without_ego_history`` (``_without_comfort`` in sessions 15-16), ``learned_hc_gate_minus_learned``,
    where the step saved both picks) to each inference's candidate-selection report, from the step's saved
    per-candidate matrix."""
    import numpy as np

    from navsim_ext.evaluation.compare import paired_score_difference

    for label, report in selection.items():
        saved = np.load(cfg.work / f"candidates_{label}" / "matrix.npz")
        epdms, rows, tokens = saved["test_epdms"], np.arange(len(saved["tokens"])), [str(t) for t in saved["tokens"]]
        head = dict(zip(tokens, epdms[rows, saved["scores"].argmax(axis=1)]))
        picks = [(name, epdms[rows, saved[name]]) for name in ("learned", "learned_subscores", "learned_ensemble",
                                                                "learned_without_motion") if name in saved]
        for name, values in picks + [("oracle", epdms.max(axis=1))]:
            report[f"{name}_minus_head"] = paired_score_difference(dict(zip(tokens, values)), head, seed=cfg.seed)
        # the same candidates, one change each: the earlier frame, the ego-history columns, the HC gate
        for better, worse in (("learned", "learned_without_motion"), ("learned", "learned_without_ego_history"),
                              ("learned", "learned_without_comfort"),
                              ("learned_hc_gate", "learned"), ("learned_ensemble_hc_gate", "learned_ensemble")):
            if better in saved and worse in saved:
                report[f"{better}_minus_{worse}"] = paired_score_difference(
                    dict(zip(tokens, epdms[rows, saved[better]])), dict(zip(tokens, epdms[rows, saved[worse]])),
                    seed=cfg.seed)
