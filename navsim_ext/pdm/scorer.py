"""PDM score of model trajectories on a metric cache: NAVSIM's ``pdm_score`` (v2 EPDMS row, v1.1 PDMS row).

Per trajectory the official code simulates [PDM-Closed reference, prediction] together, scores both (EP is
normalised across the two), returns the prediction's row and, for ORIGINAL scenes, applies the human-penalty filter
using the human trajectory simulated and scored alone. Here all proposals of a call -- reference, N predictions and
the human -- are simulated and scored in one vectorised batch; only the EP normalisation is done per (reference,
prediction) pair, which gives exactly the official per-call numbers.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple

import numpy as np

from navsim_ext.pdm.cache import MetricCache
from navsim_ext.pdm.config import PDMScorerConfig, PDMScorerConfigV1
from navsim_ext.pdm.context import DT, NUM_POSES, SceneContext, build_context
from navsim_ext.pdm.geometry import CENTER, corner_bounds, ego_corners, points_in_polygons, polygons_from_corners
from navsim_ext.pdm.metrics.comfort import comfort_v1, history_comfort
from navsim_ext.pdm.metrics.drivable_area import drivable_area_compliance
from navsim_ext.pdm.metrics.driving_direction import driving_direction_compliance
from navsim_ext.pdm.metrics.ego_areas import ONCOMING_TRAFFIC, ego_areas, in_any
from navsim_ext.pdm.metrics.extended_comfort import two_frame_extended_comfort
from navsim_ext.pdm.metrics.ego_progress import normalized_progress_v1, normalized_progress_v2, raw_progress
from navsim_ext.pdm.metrics.human_filter import apply_human_filter
from navsim_ext.pdm.metrics.lane_keeping import lane_keeping
from navsim_ext.pdm.metrics.no_at_fault_collisions import no_at_fault_collisions
from navsim_ext.pdm.metrics.time_to_collision import time_to_collision
from navsim_ext.pdm.metrics.traffic_light import traffic_light_compliance
from navsim_ext.pdm.simulator import simulate
from navsim_ext.pdm.states import StateIndex
from navsim_ext.pdm.trajectory import proposal_states_from_relative_poses

V2_KEYS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
           "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
           "history_comfort", "multiplicative_metrics_prod", "weighted_metrics", "weighted_metrics_array", "pdm_score")
V1_KEYS = ("no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound",
           "comfort", "driving_direction_compliance", "score")


@contextmanager
def _timed(timings: Optional[Dict[str, float]], stage: str) -> Iterator[None]:
    if timings is None:
        yield
        return
    start = time.perf_counter()
    yield
    timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - start


def score_proposals(cache: MetricCache, states: np.ndarray, use_history: Optional[np.ndarray] = None,
                    version: str = "v2", config: Any = None, timings: Optional[Dict[str, float]] = None,
                    ctx: Optional[SceneContext] = None) -> Dict[str, np.ndarray]:
    """All sub-scores of simulated proposals, before any EP normalisation (``PDMScorer.score_proposals`` internals).

    :param states: (P, 41, 11) simulated states; :param use_history: (P,) bool, prepend the past human states for
        history comfort (v2; the human-filter pass scores without them). :return: dict of (P,) arrays: nc, dac, ddc,
        tlc, ttc, lk, hc (v2) or c (v1), progress_raw, collision_time_idx, ttc_time_idx.
    """
    v2 = version == "v2"
    ctx = ctx if ctx is not None else build_context(cache)
    num_p, t_len = states.shape[:2]
    with _timed(timings, "geometry"):
        corners = ego_corners(states)  # (P, T, 5, 2)
        polygons = polygons_from_corners(corners)
        bounds = corner_bounds(corners[..., :4, :])
        points = np.concatenate([corners, states[:, :, None, StateIndex.POINT]], axis=2)  # + rear axle
        in_map = points_in_polygons(ctx.map_tree, ctx.map_polygons, points)  # (P, T, 6, M)
        areas = ego_areas(in_map[:, :, :5], ctx.lane_idx, ctx.drivable_idx, ctx.on_route_idx)
        center_in_intersection = in_any(in_map[:, :, CENTER], ctx.intersection_idx)
        rear_in_intersection = in_any(in_map[:, :, 5], ctx.intersection_idx)
    out: Dict[str, np.ndarray] = {}
    with _timed(timings, "metrics"):
        out["nc"], out["collision_time_idx"] = no_at_fault_collisions(
            states, corners, polygons, bounds, areas, ctx.object_polygons, ctx.object_bounds,
            ctx.object_is_static_or_stopped, ctx.object_is_agent_type)
        out["dac"] = drivable_area_compliance(areas)
        horizon = int(config.driving_direction_horizon / DT)
        out["ddc"] = driving_direction_compliance(
            corners[:, :, CENTER], areas[..., ONCOMING_TRAFFIC], center_in_intersection if v2 else None, horizon,
            config.driving_direction_compliance_threshold, config.driving_direction_violation_threshold)
        out["progress_raw"] = raw_progress(ctx.centerline, corners[:, :, CENTER])
        window = getattr(config, "future_collision_horizon_window", 1.0)
        max_shift = int(np.arange(0, int(window * 10), 3).max())
        num_eval = (t_len - 1 - max_shift + 1) if v2 else t_len
        out["ttc"], out["ttc_time_idx"] = time_to_collision(
            states, corners, areas, rear_in_intersection, ctx.object_polygons, ctx.object_bounds, num_eval,
            window, DT, config.stopped_speed_threshold)
        if v2:
            out["tlc"] = traffic_light_compliance(polygons, bounds, ctx.red_polygons, ctx.red_bounds)
            steps = int(np.ceil(config.lane_keeping_horizon_window / DT))
            out["lk"] = lane_keeping(ctx.centerline_xy, corners[:, :, CENTER], center_in_intersection,
                                     config.lane_keeping_deviation_limit, steps)
            hc = np.ones(num_p, dtype=np.float64)
            mask = np.ones(num_p, dtype=bool) if use_history is None else np.asarray(use_history, dtype=bool)
            if mask.any() and ctx.history_states is not None:
                hc[mask] = history_comfort(states[mask], ctx.history_states, DT)
            out["hc"] = hc
        else:
            out["c"] = comfort_v1(states, DT)
    return out


def _v2_rows(sub: Dict[str, np.ndarray], group: List[int], config: PDMScorerConfig) -> List[Dict[str, Any]]:
    """``PDMScorer._aggregate_pdm_scores`` + result rows for the proposals scored together in ``group``."""
    idx = np.asarray(group)
    multi = np.stack([sub["nc"][idx], sub["dac"][idx], sub["tlc"][idx], sub["ddc"][idx]])  # MultiMetricIndex order
    prod = multi.prod(axis=0)
    weighted = np.zeros((5, len(idx)), dtype=np.float64)
    weighted[0] = normalized_progress_v2(sub["progress_raw"][idx], prod, config.progress_distance_threshold)
    weighted[1], weighted[2], weighted[3] = sub["ttc"][idx], sub["lk"][idx], sub["hc"][idx]
    weights = config.weighted_metrics_array
    mask = np.array([True, True, True, True, False])  # EC is not part of the scorer's own pdm_score
    score = (weighted[mask] * weights[mask, None]).sum(axis=0) / weights[mask].sum()
    pdm = prod * score
    return [dict(no_at_fault_collisions=float(multi[0, j]), drivable_area_compliance=float(multi[1, j]),
                 driving_direction_compliance=float(multi[3, j]), traffic_light_compliance=float(multi[2, j]),
                 ego_progress=float(weighted[0, j]), time_to_collision_within_bound=float(weighted[1, j]),
                 lane_keeping=float(weighted[2, j]), history_comfort=float(weighted[3, j]),
                 multiplicative_metrics_prod=float(prod[j]), weighted_metrics=weighted[:, j].copy(),
                 weighted_metrics_array=weights.copy(), pdm_score=float(pdm[j])) for j in range(len(idx))]


def _v1_rows(sub: Dict[str, np.ndarray], group: List[int], config: PDMScorerConfigV1) -> List[Dict[str, Any]]:
    """v1.1 ``PDMScorer._aggregate_scores`` + the ``PDMResults`` row of each proposal in ``group``."""
    idx = np.asarray(group)
    multi = np.stack([sub["nc"][idx], sub["dac"][idx]])
    prod = multi.prod(axis=0)
    weighted = np.stack([normalized_progress_v1(sub["progress_raw"][idx], prod, config.progress_distance_threshold),
                         sub["ttc"][idx], sub["c"][idx], sub["ddc"][idx]])
    weights = config.weighted_metrics_array
    score = prod * ((weighted * weights[..., None]).sum(axis=0) / weights.sum())
    return [dict(no_at_fault_collisions=float(multi[0, j]), drivable_area_compliance=float(multi[1, j]),
                 ego_progress=float(weighted[0, j]), time_to_collision_within_bound=float(weighted[1, j]),
                 comfort=float(weighted[2, j]), driving_direction_compliance=float(weighted[3, j]),
                 score=float(score[j])) for j in range(len(idx))]


def _as_pose_batch(poses: Any) -> tuple:
    """(N, 8, 3) array / list of Trajectory-like objects -> (array, interval_s)."""
    interval = 0.5
    if hasattr(poses, "poses"):
        sampling = getattr(poses, "trajectory_sampling", None)
        interval = float(getattr(sampling, "interval_length", None) or 0.5)
        poses = np.asarray(poses.poses, dtype=np.float64)[None]
    elif isinstance(poses, (list, tuple)) and poses and hasattr(poses[0], "poses"):
        sampling = getattr(poses[0], "trajectory_sampling", None)
        interval = float(getattr(sampling, "interval_length", None) or 0.5)
        poses = np.stack([np.asarray(p.poses, dtype=np.float64) for p in poses])
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[-1] != 3 or poses.shape[1] < 1:
        raise ValueError(f"trajectory poses must be (N, num_poses, 3) = (x, y, heading), got shape {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError("trajectory poses contain non-finite values (nan/inf)")
    return poses, interval


def _resolve(cache: MetricCache, version: Optional[str], config: Any) -> tuple:
    version = version or cache.version
    if version not in ("v1", "v2"):
        raise ValueError(f"version must be 'v1' or 'v2', got {version!r}")
    if version != cache.version:
        raise ValueError(f"{cache.source or cache.token}: this is a {cache.version} metric cache; score it with "
                         f"version={cache.version!r} (v1.1 and v2 caches differ: 51 vs 41 frames, traffic lights)")
    if config is None:
        config = PDMScorerConfig() if version == "v2" else PDMScorerConfigV1()
    return version, config


def pdm_score_batch(cache: MetricCache, poses: Any, version: Optional[str] = "v2", config: Any = None,
                    timings: Optional[Dict[str, float]] = None) -> List[Dict[str, Any]]:
    """Score N trajectories on one cache, each exactly as one official ``pdm_score`` call would.

    :param poses: (N, 8, 3) poses in the t0 rear-axle frame at 0.5 s steps (or a list of Trajectory objects).
    :return: N dicts: the v2 row (``V2_KEYS``) or v1.1 row (``V1_KEYS``), plus ``simulated_states`` (41, 11).
    """
    version, config = _resolve(cache, version, config)
    batch, interval = _as_pose_batch(poses)
    ctx = build_context(cache)
    with_human = version == "v2" and bool(config.human_penalty_filter) and cache.scene_type == 0
    if with_human and cache.human_poses is None:
        raise ValueError(f"{cache.source or cache.token}: ORIGINAL scene without a human trajectory; the human "
                         "penalty filter needs it (set human_penalty_filter=False to score without the filter)")
    with _timed(timings, "simulation"):
        rel = np.concatenate([batch, cache.human_poses[None]], axis=0) if with_human else batch
        predicted = proposal_states_from_relative_poses(cache.ego_state, rel, interval, NUM_POSES, DT, cache.t0_us)
        inputs = np.concatenate([ctx.reference_states[None], predicted], axis=0)
        states = simulate(cache.ego_state, inputs, DT)
    return score_simulated(cache, states, with_human, version, config, timings)


def score_simulated(cache: MetricCache, states: np.ndarray, with_human: bool, version: Optional[str] = "v2",
                    config: Any = None, timings: Optional[Dict[str, float]] = None) -> List[Dict[str, Any]]:
    """Rows for already simulated proposals: ``states`` (1 + N (+1), 41, 11) = [reference, N predictions, human?].

    Each prediction is normalised against the reference only, the human (last row when ``with_human``) alone and
    without history comfort, as the official per-call code does.
    """
    version, config = _resolve(cache, version, config)
    states = np.asarray(states, dtype=np.float64)
    n = len(states) - 1 - int(with_human)
    if states.ndim != 3 or states.shape[1:] != (NUM_POSES + 1, 11) or n < 1:
        raise ValueError(f"score_simulated: expected (1 + N{' + 1' if with_human else ''}, 41, 11) states, "
                         f"got {states.shape}")
    use_history = np.ones(len(states), dtype=bool)
    if with_human:
        use_history[-1] = False  # the filter scores the human with human_past_trajectory=None
    sub = score_proposals(cache, states, use_history, version, config, timings)
    results: List[Dict[str, Any]] = []
    with _timed(timings, "metrics"):
        human_row = _v2_rows(sub, [len(states) - 1], config)[0] if with_human else None
        for i in range(1, n + 1):
            if version == "v2":
                row = _v2_rows(sub, [0, i], config)[1]
                if human_row is not None:
                    row = apply_human_filter(row, human_row)
            else:
                row = _v1_rows(sub, [0, i], config)[1]
            row["simulated_states"] = states[i]
            results.append(row)
    return results


def pdm_score(cache: MetricCache, poses: Any, version: Optional[str] = "v2", config: Any = None,
              timings: Optional[Dict[str, float]] = None) -> Dict[str, Any]:
    """Official ``pdm_score`` row of one trajectory ((8, 3) poses or a Trajectory) plus ``simulated_states``.

    ``timings``, if given, accumulates seconds spent in "simulation", "geometry" and "metrics".
    """
    if hasattr(poses, "poses"):
        return pdm_score_batch(cache, poses, version, config, timings)[0]
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 2:
        raise ValueError(f"pdm_score expects one trajectory (num_poses, 3); use pdm_score_batch for {poses.shape}")
    return pdm_score_batch(cache, poses[None], version, config, timings)[0]


def one_stage_score(row: Dict[str, Any], two_frame_extended_comfort: Optional[float]) -> float:
    """Official ``run_pdm_score_one_stage.compute_final_scores`` for one v2 row: EPDMS with EC, or without its
    weight when EC is undefined (None / NaN; the scene has no predecessor 0.5 s earlier)."""
    weighted = np.array(row["weighted_metrics"], dtype=np.float64).copy()
    weights = np.array(row["weighted_metrics_array"], dtype=np.float64).copy()
    ec = np.nan if two_frame_extended_comfort is None else float(two_frame_extended_comfort)
    if np.isnan(ec):
        weighted[4] = 0.0
        weights[4] = 0.0
    else:
        weighted[4] = ec
    total = weights.sum()
    if total == 0.0:
        return float("nan")
    return float(row["multiplicative_metrics_prod"] * ((weighted * weights).sum() / total))


def infer_start_adjacent_mapping(frames: Iterable[Tuple[str, str, float, int]],
                                 time_gap_threshold: float = 0.55) -> Dict[str, str]:
    """Official ``infer_start_adjacent_mapping``: per log, ORIGINAL frames sorted by start time; each frame maps to
    its predecessor when they start at most ``time_gap_threshold`` s apart.

    :param frames: (token, log_name, start_time_s, scene_type) per scored frame. :return: {token: previous token}.
    """
    by_log: Dict[str, List[Tuple[float, str]]] = {}
    for token, log_name, start_s, scene_type in frames:
        if int(scene_type) == 0:
            by_log.setdefault(log_name, []).append((float(start_s), token))
    mapping: Dict[str, str] = {}
    for entries in by_log.values():
        entries.sort(key=lambda entry: entry[0])
        for (t_prev, prev), (t_cur, cur) in zip(entries[:-1], entries[1:]):
            if abs(t_cur - t_prev) <= time_gap_threshold:
                mapping[cur] = prev
    return mapping


def one_stage_scores(rows: Dict[str, Dict[str, Any]], start_times_s: Dict[str, float],
                     mapping: Dict[str, str]) -> Dict[str, Tuple[Optional[float], float]]:
    """EC and the one-stage EPDMS of every token (``create_scene_aggregators`` + ``compute_final_scores``).

    :param rows: v2 rows (with ``simulated_states``) per token; :param start_times_s: scene start time per token;
    :param mapping: {token: previous token} (:func:`infer_start_adjacent_mapping`). :return: {token: (EC, score)}.
    """
    out: Dict[str, Tuple[Optional[float], float]] = {}
    for token, row in rows.items():
        ec: Optional[float] = None
        previous = mapping.get(token)
        if previous is not None:
            interval = start_times_s[token] - start_times_s[previous]
            ec = two_frame_extended_comfort(rows[previous]["simulated_states"], row["simulated_states"], interval)
        out[token] = (ec, one_stage_score(row, ec))
    return out
