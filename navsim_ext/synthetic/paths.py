"""Dense driving paths along lane chains: pose, curvature and curve-limited speed per arc length, plus the
lane (connector) spans a traffic controller needs for lights and yielding."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from navsim_ext.maps.geometry import arc_length, headings, resample
from navsim_ext.maps.queries import VectorMapAPI
from navsim_ext.maps.route import lanes_centerline

PATH_SPACING_M = 0.5
MAX_LATERAL_ACCEL = 2.0  # m/s^2, comfortable curve speed sqrt(a_lat / kappa)
CURVE_BRAKE = 1.2  # m/s^2, how early curve speeds are anticipated
HEADING_SMOOTHING_M = 2.0  # Gaussian sigma along the path: lane polylines have heading steps at their vertices


@dataclass
class Span:
    """The part [s0, s1) of a path on lane ``lane_id`` (``light_id`` / ``turn`` set for connectors)."""

    s0: float
    s1: float
    lane_id: str
    is_connector: bool
    light_id: Optional[str]
    turn: Optional[str]


@dataclass
class Path:
    points: np.ndarray  # (N, 2)
    s: np.ndarray  # (N,)
    heading: np.ndarray  # (N,) unwrapped
    curvature: np.ndarray  # (N,)
    v_limit: np.ndarray  # (N,) m/s
    spans: List[Span]
    lane_ids: List[str]

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def pose(self, s_query) -> np.ndarray:
        """(..., 3) x, y, heading at arc length(s) (clamped to the ends; beyond the end, extrapolated straight)."""
        s_query = np.asarray(s_query, dtype=np.float64)
        over = np.maximum(s_query - self.s[-1], 0.0)
        sq = np.clip(s_query, 0.0, self.s[-1])
        x = np.interp(sq, self.s, self.points[:, 0])
        y = np.interp(sq, self.s, self.points[:, 1])
        h = np.interp(sq, self.s, self.heading)
        x = x + over * np.cos(self.heading[-1])
        y = y + over * np.sin(self.heading[-1])
        return np.stack([x, y, h], axis=-1)

    def pose_at(self, s_query: float):
        """Scalar fast path of :meth:`pose`: (x, y, heading) floats at one arc length."""
        s = self.s
        if s_query >= s[-1]:
            over = s_query - s[-1]
            h = float(self.heading[-1])
            return (float(self.points[-1, 0]) + over * math.cos(h), float(self.points[-1, 1]) + over * math.sin(h), h)
        if s_query <= 0.0:
            return (float(self.points[0, 0]), float(self.points[0, 1]), float(self.heading[0]))
        i = int(np.searchsorted(s, s_query, side="right")) - 1
        u = (s_query - s[i]) / max(s[i + 1] - s[i], 1e-9)
        p0, p1 = self.points[i], self.points[i + 1]
        return (float(p0[0] + u * (p1[0] - p0[0])), float(p0[1] + u * (p1[1] - p0[1])),
                float(self.heading[i] + u * (self.heading[i + 1] - self.heading[i])))

    def curvature_at(self, s_query) -> np.ndarray:
        return np.interp(s_query, self.s, self.curvature)

    def speed_limit_at(self, s_query) -> np.ndarray:
        return np.interp(s_query, self.s, self.v_limit)

    def span_at(self, s_query: float) -> Optional[Span]:
        for span in self.spans:
            if span.s0 <= s_query < span.s1:
                return span
        return None

    def project(self, points: np.ndarray, s_lo: float, s_hi: float) -> Tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset ``(M,)`` of points, searched within path window [s_lo, s_hi]."""
        i0 = max(int(np.searchsorted(self.s, s_lo)) - 1, 0)
        i1 = min(int(np.searchsorted(self.s, s_hi)) + 1, len(self.s) - 1)
        if i1 - i0 < 1:
            i0, i1 = max(i1 - 1, 0), min(i0 + 1, len(self.s) - 1)
        win = self.points[i0:i1 + 1]
        d2 = np.sum((points[:, None, :] - win[None]) ** 2, axis=-1)
        k = np.argmin(d2, axis=1) + i0
        h = self.heading[k]
        rel = points - self.points[k]
        along = np.cos(h) * rel[:, 0] + np.sin(h) * rel[:, 1]
        lateral = -np.sin(h) * rel[:, 0] + np.cos(h) * rel[:, 1]
        return self.s[k] + along, lateral


def smoothstep(u: np.ndarray) -> np.ndarray:
    """Quintic 0 -> 1 ramp with zero slope and curvature at both ends (a comfortable lane-change profile)."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def gaussian_smooth(values: np.ndarray, sigma_samples: float) -> np.ndarray:
    """(N,) values convolved with a Gaussian of ``sigma_samples``; the ends are padded with the end values."""
    half = int(np.ceil(3.0 * sigma_samples))
    if half < 1 or len(values) < 2:
        return values
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_samples) ** 2)
    return np.convolve(np.pad(values, half, mode="edge"), kernel / kernel.sum(), mode="valid")


def build_path(api: VectorMapAPI, lane_ids: Sequence[str], lateral_profile=None,
               speed_factor: float = 1.0) -> Path:
    """Path along a chain of lanes; ``lateral_profile(s) -> offset`` (left +) bends it (lane changes, nudges)."""
    line = resample(lanes_centerline(api, lane_ids), PATH_SPACING_M)
    if lateral_profile is not None:
        s_ref = arc_length(line)
        lat = lateral_profile(s_ref)
        h = headings(line)
        line = line + lat[:, None] * np.stack([-np.sin(h), np.cos(h)], axis=1)
        line = resample(line, PATH_SPACING_M)
    s = arc_length(line)
    # a smooth heading (hence curvature, yaw rate and yaw acceleration) as a driver steers it; the positions are
    # kept, the heading differs from the polyline's chord direction by far less than a degree
    heading = gaussian_smooth(np.unwrap(headings(line)), HEADING_SMOOTHING_M / PATH_SPACING_M)
    ds = np.maximum(np.gradient(s), 1e-6)
    curvature = np.gradient(heading) / ds
    # light smoothing: finite differences of a polyline are noisy
    kernel = np.ones(9) / 9.0
    curvature = np.convolve(np.pad(curvature, 4, mode="edge"), kernel, mode="valid")
    spans, s_cursor = [], 0.0
    for lane_id in lane_ids:
        lane = api.get_lane(lane_id)
        length = lane.length
        light = api.traffic_light_of(lane_id)
        spans.append(Span(s_cursor, s_cursor + length, lane_id, lane.layer == "LANE_CONNECTOR",
                          None if light is None else light.id, lane.turn_type))
        s_cursor += length
    spans[-1].s1 = max(spans[-1].s1, float(s[-1])) + 1e6  # the last lane continues beyond the map
    limit = np.array([(api.get_lane(_lane_at(spans, si)).speed_limit_mps or 13.4) for si in s]) * speed_factor
    limit = np.minimum(limit, np.sqrt(MAX_LATERAL_ACCEL / np.maximum(np.abs(curvature), 1e-4)))
    for i in range(len(limit) - 2, -1, -1):  # anticipate curves: v^2 <= v_next^2 + 2 b ds
        limit[i] = min(limit[i], np.sqrt(limit[i + 1] ** 2 + 2.0 * CURVE_BRAKE * (s[i + 1] - s[i])))
    return Path(line, s, heading, curvature, limit, spans, list(lane_ids))


def _lane_at(spans: List[Span], s: float) -> str:
    for span in spans:
        if s < span.s1:
            return span.lane_id
    return spans[-1].lane_id

