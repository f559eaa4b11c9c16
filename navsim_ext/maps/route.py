"""Route search over the roadblock graph and the lane centreline along a route.

``route_search`` is a Dijkstra over roadblocks weighted by their mean lane length (what PDM's route
correction walks); ``route_centerline`` strings lane centrelines through the route roadblocks, the
"centerline" that PDM-Closed follows and that NAVSIM's driving command is derived from.
"""
from __future__ import annotations

import heapq
from typing import List, Optional, Sequence

import numpy as np

from navsim_ext.maps.geometry import arc_length, project
from navsim_ext.maps.queries import VectorMapAPI


def roadblock_length(api: VectorMapAPI, roadblock_id: str) -> float:
    rb = api.get_roadblock(roadblock_id)
    return float(np.mean([api.get_lane(i).length for i in rb.lane_ids])) if rb.lane_ids else 0.0


def route_search(api: VectorMapAPI, start_roadblock_id: str, goal_roadblock_id: str,
                 max_expansions: int = 100000) -> List[str]:
    """Shortest roadblock-id sequence from start to goal (both included); ValueError if unreachable."""
    api.get_roadblock(start_roadblock_id)
    api.get_roadblock(goal_roadblock_id)
    best = {start_roadblock_id: 0.0}
    parent = {start_roadblock_id: None}
    heap = [(0.0, start_roadblock_id)]
    expansions = 0
    while heap:
        cost, node = heapq.heappop(heap)
        if node == goal_roadblock_id:
            path = []
            while node is not None:
                path.append(node)
                node = parent[node]
            return path[::-1]
        if cost > best.get(node, float("inf")):
            continue
        expansions += 1
        if expansions > max_expansions:
            break
        for nxt in sorted(api.get_roadblock(node).successor_ids):
            c = cost + roadblock_length(api, nxt)
            if c < best.get(nxt, float("inf")) - 1e-9:
                best[nxt], parent[nxt] = c, node
                heapq.heappush(heap, (c, nxt))
    raise ValueError(f"map {api.map_name}: no route from roadblock {start_roadblock_id} to {goal_roadblock_id}")


def route_lanes(api: VectorMapAPI, roadblock_ids: Sequence[str], start_lane_id: Optional[str] = None) -> List[str]:
    """One lane per route roadblock forming a connected chain (start lane optional); raises if none connects.

    Picks, at every step, a successor lane inside the next roadblock, preferring straight connectors
    and lanes that keep a continuation further down the route (a depth-first search).
    """
    if not roadblock_ids:
        return []
    first = api.get_roadblock(roadblock_ids[0])
    starts = [start_lane_id] if start_lane_id is not None else list(first.lane_ids)

    def extend(lane_id: str, k: int) -> Optional[List[str]]:
        if k == len(roadblock_ids) - 1:
            return [lane_id]
        nxt_rb = roadblock_ids[k + 1]
        cands = [i for i in api.get_lane(lane_id).successor_ids if api.get_lane(i).roadblock_id == nxt_rb]
        cands.sort(key=lambda i: (api.get_lane(i).turn_type not in (None, "straight"), i))
        for cand in cands:
            rest = extend(cand, k + 1)
            if rest is not None:
                return [lane_id] + rest
        return None

    for lane_id in starts:
        chain = extend(lane_id, 0)
        if chain is not None:
            return chain
    raise ValueError(f"map {api.map_name}: route {list(roadblock_ids)} has no connected lane sequence")


def lanes_centerline(api: VectorMapAPI, lane_ids: Sequence[str]) -> np.ndarray:
    """Concatenated centreline ``(N, 2)`` of a chain of lanes (duplicate joint points removed)."""
    parts = []
    for i, lane_id in enumerate(lane_ids):
        pts = api.get_lane(lane_id).centerline
        parts.append(pts if i == 0 else pts[1:])
    line = np.concatenate(parts)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-6])
    return line[keep]


def route_centerline(api: VectorMapAPI, roadblock_ids: Sequence[str], start_xy: Optional[Sequence[float]] = None) -> np.ndarray:
    """Centreline ``(N, 3)`` (x, y, heading) along the route; the first lane is the one nearest ``start_xy``."""
    start_lane = None
    if start_xy is not None:
        first = api.get_roadblock(roadblock_ids[0])
        dists = []
        for lane_id in first.lane_ids:
            _, lat = project(api.get_lane(lane_id).centerline, np.asarray(start_xy, dtype=np.float64)[None, :2])
            dists.append((abs(float(lat[0])), lane_id))
        # try lanes nearest first: the nearest one may not continue along the route
        for _, lane_id in sorted(dists):
            try:
                line = lanes_centerline(api, route_lanes(api, roadblock_ids, lane_id))
                break
            except ValueError:
                continue
        else:
            raise ValueError(f"map {api.map_name}: route {list(roadblock_ids)} has no connected lane sequence")
    else:
        line = lanes_centerline(api, route_lanes(api, roadblock_ids, start_lane))
    d = np.diff(line, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([line, np.concatenate([h, h[-1:]])[:, None]], axis=1)


def driving_command(route_line: np.ndarray, ego_xy: Sequence[float], lookahead_m: float = 20.0,
                    threshold_m: float = 2.0) -> np.ndarray:
    """NAVSIM/OpenScene driving command one-hot ``(4,)`` [left, straight, right, unknown].

    The ego is projected onto the route centreline ``(N, >=2)``; the centreline point ``lookahead_m`` further
    is expressed in the frame of the projected point (its tangent): lateral >= +threshold -> left,
    <= -threshold -> right, else straight. An empty/degenerate route gives unknown.
    """
    cmd = np.zeros(4, dtype=np.int64)
    if route_line is None or len(route_line) < 2:
        cmd[3] = 1
        return cmd
    line = np.asarray(route_line, dtype=np.float64)[:, :2]
    s = arc_length(line)
    s0, _ = project(line, np.asarray(ego_xy, dtype=np.float64)[None, :2], s)
    s_target = s0[0] + lookahead_m
    if s_target > s[-1]:
        # extrapolate straight beyond the route end
        tangent = line[-1] - line[-2]
        tangent /= max(np.linalg.norm(tangent), 1e-9)
        target = line[-1] + tangent * (s_target - s[-1])
    else:
        target = np.array([np.interp(s_target, s, line[:, 0]), np.interp(s_target, s, line[:, 1])])
    k = int(np.clip(np.searchsorted(s, s0[0], side="right") - 1, 0, len(s) - 2))
    origin = np.array([np.interp(s0[0], s, line[:, 0]), np.interp(s0[0], s, line[:, 1])])
    t = line[k + 1] - line[k]
    heading = np.arctan2(t[1], t[0])
    rel = target - origin
    lateral = -np.sin(heading) * rel[0] + np.cos(heading) * rel[1]
    if lateral >= threshold_m:
        cmd[0] = 1
    elif lateral <= -threshold_m:
        cmd[2] = 1
    else:
        cmd[1] = 1
    return cmd
