"""bench/self_scoring.py's analyses of the scored worlds: where the picks lose, how PIE's BEV drivable column agrees
with the true map, and what the worlds' rows add as re-ranker columns.

- :func:`by_scene_kind`: the picks' EPDMS, DAC, NC and EP per site and manoeuvre of the synthetic world, with each
  group's share of the gap to the oracle in points.
- :func:`drivable_agreement`: the re-ranker's ``tracked_off_steps`` (share of the tracked path's states with a
  footprint point off PIE's predicted drivable area) against the scorer's DAC of the same tracked path on the true
  map: how many of the candidates the map fails the BEV sees, and how many it fails wrongly - against the real
  scoring's DAC (after EPDMS's human filter) and against the raw geometry (the worlds' DAC column, no filter).
- :func:`fits_with_worlds`: each of :data:`VARIANTS` appends some of the nine
  :data:`bench.reranker_ceilings.WORLD_KEYS` columns of both perceived worlds (constant velocity, route leads
  braking) to the re-ranker's features and refits it on the training scenes (``seeds`` fits each; mean test EPDMS,
  seed 0 paired against the default fit). The worlds hold PIE's boxes and the **true** map, so every map-side
  column is privileged - EP doubly: the scorer divides a candidate's progress by that of PDM-Closed in the metric
  cache, which planned with the true objects. The single-term variants say which column carries a gain.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from bench.reranker_ceilings import MAP, OBJECTS, WORLD_KEYS, appended

BOTH = ("perceived_cv", "perceived_lead_brake")
DAC, DDC, TLC, EP, LK = (WORLD_KEYS.index(k) for k in (
    "drivable_area_compliance", "driving_direction_compliance", "traffic_light_compliance", "ego_progress",
    "lane_keeping"))
VARIANTS: Dict[str, Any] = {  # name -> (worlds, WORLD_KEYS columns) appended, None = the re-ranker as fitted
    "default": None,
    "+perceived_worlds_all": (BOTH, tuple(range(len(WORLD_KEYS)))),
    "+perceived_worlds_nc_ttc": (BOTH, OBJECTS),
    "+perceived_worlds_map_side": (BOTH, MAP),
    "+perceived_worlds_dac": (BOTH, (DAC,)),
    "+perceived_worlds_ep": (BOTH, (EP,)),
    "+perceived_worlds_ddc_lk_tlc": (BOTH, (DDC, LK, TLC)),
    "+perceived_worlds_map_side_no_ep": (BOTH, (DAC, DDC, LK, TLC)),
}
BREAKDOWN = ("head", "learned", "oracle", "true_rule", "true_vehicles_rule", "perceived_rule",
             "learned_nc_gate_perceived_own_path")  # the picks by_scene_kind splits by site and manoeuvre


def scene_kinds(work: Path) -> Dict[str, Dict[str, bool]]:
    """``{token: {"site=...": bool, "ego_maneuver=...": bool}}`` of the synthetic world's ``metadata/scenes.csv``
    ({} when the folder has none, e.g. a real NAVSIM split)."""
    from navsim_ext.synthetic.scene_breakdown import read_scene_kinds

    return read_scene_kinds(work / "world") if (work / "world" / "metadata" / "scenes.csv").is_file() else {}


def site_masks(kinds: Dict[str, Dict[str, bool]], tokens: List[str]) -> Dict[str, np.ndarray]:
    """``{"site=<value>": (len(tokens),) bool}`` of :func:`scene_kinds` for these tokens, in order ({} without)."""
    sites = sorted({name for own in kinds.values() for name in own if name.startswith("site=")})
    return {site: np.array([kinds[t][site] for t in tokens], dtype=bool) for site in sites}


def drivable_report(work: Path, test: Dict[str, np.ndarray], worlds: Dict[str, np.ndarray], chosen, n: int):
    """:func:`drivable_agreement` over all scenes and per site ({} without the tracked columns), against two truths:
    ``scored``, the candidates' DAC in the real scoring (after EPDMS's human filter: a scene where the human leaves
    the drivable area too counts no candidate off), and ``true_map``, the raw geometry (the worlds' DAC, no filter)."""
    from pie_agent.candidate_scorer import SUBSCORE_NAMES, feature_layout

    if "tracked_off_steps" not in feature_layout(test["features"].shape[-1]):
        return {}
    groups = {"all": np.ones(n, bool), **site_masks(scene_kinds(work), [str(t) for t in test["tokens"][:n]])}
    picked = {name: chosen[name] for name in ("head", "learned", "oracle")}
    scored = test["subscores"][:n][..., SUBSCORE_NAMES.index("drivable_area_compliance")]
    return {"scored": drivable_agreement(test["features"][:n], scored, groups, picked),
            "true_map": drivable_agreement(test["features"][:n], worlds["perceived_cv"][..., DAC], groups, picked)}


def by_scene_kind(work: Path, tokens: List[str], picked: Dict[str, np.ndarray], subscores: Dict[str, np.ndarray],
                  names=BREAKDOWN) -> Dict[str, Any]:
    """Mean EPDMS, DAC, NC and EP of the picks ``names`` per site and manoeuvre of the synthetic world's
    ``metadata/scenes.csv`` (absent: {}), with each group's share of the gap to the oracle in points (``names`` must
    hold ``oracle``); ``picked`` (N,) EPDMS and ``subscores`` N sub-score dicts per pick, in ``tokens`` order."""
    from navsim_ext.synthetic.scene_breakdown import scores_by_label

    kinds = scene_kinds(work)
    if not kinds:
        return {}
    metrics = ("drivable_area_compliance", "no_at_fault_collisions", "ego_progress")
    scores = {name: {t: {"score": float(picked[name][i]), **{m: float(subscores[name][i][m]) for m in metrics}}
                     for i, t in enumerate(tokens)} for name in names if name in picked}
    return scores_by_label(kinds, scores, ("score", *metrics), reference="oracle", with_none=False)


def fits_with_worlds(train: Dict[str, np.ndarray], test: Dict[str, np.ndarray], train_worlds: Dict[str, np.ndarray],
                     test_worlds: Dict[str, np.ndarray], n: int, seeds: int,
                     variants: Dict[str, Any] = VARIANTS) -> Dict[str, Any]:
    """Scored sets (``features`` (N, K, F), ``epdms`` (N, K), ``tokens``) and their stacked world rows (N, K, 9) ->
    ``{"train_scenes", "variants": {name: {columns_added, test_epdms_mean, test_epdms_per_seed,
    minus_default_seed0}}}`` over the first ``n`` test scenes."""
    import torch

    from navsim_ext.evaluation.compare import paired_score_difference
    from pie_agent.candidate_scorer import fit_scorer

    m = len(next(iter(train_worlds.values())))
    rows, tokens = np.arange(n), [str(t) for t in test["tokens"][:n]]
    out: Dict[str, Any] = {}
    first: Dict[str, np.ndarray] = {}
    for name, spec in variants.items():
        x_train = appended(train["features"][:m], train_worlds, spec)
        x_test = appended(test["features"][:n], test_worlds, spec)
        picked = []
        for seed in range(seeds):
            scorer = fit_scorer(x_train, train["epdms"][:m], seed=seed).scorer.eval()
            with torch.no_grad():
                chosen = scorer(torch.from_numpy(x_test)).argmax(dim=-1).numpy()
            picked.append(test["epdms"][:n][rows, chosen])
        first[name] = picked[0]
        out[name] = {"columns_added": int(x_test.shape[-1] - test["features"].shape[-1]), "columns": columns_of(spec),
                     "test_epdms_mean": round(100 * float(np.mean([p.mean() for p in picked])), 2),
                     "test_epdms_per_seed": [round(100 * float(p.mean()), 2) for p in picked]}
        if name != "default" and "default" in first:
            out[name]["minus_default_seed0"] = paired_score_difference(dict(zip(tokens, first[name])),
                                                                       dict(zip(tokens, first["default"])))
        print(f"fit {name:34s} {out[name]['test_epdms_mean']:6.2f}  {out[name]['test_epdms_per_seed']}", flush=True)
    return {"train_scenes": m, "variants": out}


def off_road_agreement(flagged: np.ndarray, true_off: np.ndarray) -> Dict[str, Any]:
    """Same-shape bool arrays: a check's off-road calls and the truth's -> ``candidates``, ``true_off``,
    ``bev_off`` (flagged), ``both``, ``recall`` (both / true_off) and ``precision`` (both / flagged), None on 0 / 0."""
    flagged, true_off = np.asarray(flagged, dtype=bool), np.asarray(true_off, dtype=bool)
    both = int((flagged & true_off).sum())
    return {"candidates": int(flagged.size), "true_off": int(true_off.sum()), "bev_off": int(flagged.sum()),
            "both": both, "recall": round(both / true_off.sum(), 3) if true_off.sum() else None,
            "precision": round(both / flagged.sum(), 3) if flagged.sum() else None}


def drivable_agreement(features: np.ndarray, true_dac: np.ndarray, groups: Dict[str, np.ndarray],
                       picked: Optional[Dict[str, np.ndarray]] = None) -> Dict[str, Any]:
    """(N, K, F) re-ranker features with the tracked columns, (N, K) true-map DAC of the same tracked paths (NaN:
    undefined) and scene groups ``{name: (N,) bool}`` -> per group: candidates, ``true_off`` (DAC 0), ``bev_off``
    (the BEV has a state off), ``both``, ``recall`` (both / true_off) and ``precision`` (both / bev_off), and for
    each ``picked`` (N,) candidate index the same counts over the picks."""
    from pie_agent.candidate_scorer import feature_layout

    layout = feature_layout(features.shape[-1])
    if "tracked_off_steps" not in layout:
        raise ValueError(f"drivable_agreement: a {features.shape[-1]}-column layout has no tracked_off_steps")
    bev_off = features[..., layout.index("tracked_off_steps")] > 0
    true_off = np.nan_to_num(true_dac, nan=1.0) < 0.5
    rows = np.arange(len(bev_off))
    out = {}
    for name, mask in groups.items():
        out[name] = off_road_agreement(bev_off[mask], true_off[mask])
        for pick, index in (picked or {}).items():
            out[name][f"{pick}_pick"] = off_road_agreement(bev_off[rows, index][mask], true_off[rows, index][mask])
    return out


def columns_of(spec: Optional[Tuple]) -> List[str]:
    """The appended columns' names, ``<world>/<WORLD_KEYS name>``, for a variant's spec (none for None)."""
    return [] if spec is None else [f"{w}/{WORLD_KEYS[c]}" for w in spec[0] for c in spec[1]]


__all__ = ["VARIANTS", "BREAKDOWN", "scene_kinds", "site_masks", "by_scene_kind", "drivable_report", "drivable_agreement",
           "off_road_agreement", "fits_with_worlds", "columns_of"]
