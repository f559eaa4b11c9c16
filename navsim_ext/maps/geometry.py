"""Small vectorised polyline helpers shared by the map builder, the queries and the synthetic world.

A polyline is an ``(N, 2)`` float64 array of x, y points; its arc length ``s`` starts at 0.
"""
from __future__ import annotations

from typing import Tuple

import numpy as np


def arc_length(polyline: np.ndarray) -> np.ndarray:
    """Cumulative arc length ``(N,)`` of an ``(N, 2)`` polyline, starting at 0."""
    steps = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def headings(polyline: np.ndarray) -> np.ndarray:
    """Tangent heading ``(N,)`` at every vertex (forward difference, last one repeated)."""
    d = np.diff(polyline, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


def resample(polyline: np.ndarray, spacing: float) -> np.ndarray:
    """Resample an ``(N, 2)`` polyline at (almost) uniform ``spacing``; keeps both end points."""
    s = arc_length(polyline)
    n = max(int(np.ceil(s[-1] / spacing)), 1) + 1
    s_new = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(s_new, s, polyline[:, 0]), np.interp(s_new, s, polyline[:, 1])], axis=1)


def offset(polyline: np.ndarray, lateral: float) -> np.ndarray:
    """Shift a polyline sideways by ``lateral`` metres (positive = left of the travel direction)."""
    h = headings(polyline)
    # vertex normals from the averaged neighbouring segment directions avoid kinks at joints
    if len(polyline) > 2:
        d = np.diff(polyline, axis=0)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        t = np.concatenate([d[:1], d[:-1] + d[1:], d[-1:]])
        h = np.arctan2(t[:, 1], t[:, 0])
    normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
    return polyline + lateral * normal


def interpolate_pose(polyline: np.ndarray, s_query: np.ndarray, s: np.ndarray = None) -> np.ndarray:
    """Poses ``(M, 3)`` (x, y, heading) at arc lengths ``s_query`` ``(M,)``, clamped to the ends."""
    if s is None:
        s = arc_length(polyline)
    s_query = np.clip(np.asarray(s_query, dtype=np.float64), 0.0, s[-1])
    x = np.interp(s_query, s, polyline[:, 0])
    y = np.interp(s_query, s, polyline[:, 1])
    seg = np.clip(np.searchsorted(s, s_query, side="right") - 1, 0, len(s) - 2)
    d = polyline[seg + 1] - polyline[seg]
    return np.stack([x, y, np.arctan2(d[:, 1], d[:, 0])], axis=1)


def project(polyline: np.ndarray, points: np.ndarray, s: np.ndarray = None) -> Tuple[np.ndarray, np.ndarray]:
    """Project ``(M, 2)`` points onto the polyline; returns arc length ``(M,)`` and signed lateral ``(M,)`` (left +)."""
    if s is None:
        s = arc_length(polyline)
    a = polyline[:-1][None]  # (1, K, 2)
    ab = np.diff(polyline, axis=0)[None]
    seg_len2 = np.maximum(np.sum(ab**2, axis=-1), 1e-12)
    ap = points[:, None, :] - a  # (M, K, 2)
    t = np.clip(np.sum(ap * ab, axis=-1) / seg_len2, 0.0, 1.0)
    foot = a + t[..., None] * ab
    dist2 = np.sum((points[:, None, :] - foot) ** 2, axis=-1)
    k = np.argmin(dist2, axis=1)
    rows = np.arange(len(points))
    seg_len = np.sqrt(seg_len2[0, k])
    s_out = s[k] + t[rows, k] * seg_len
    cross = ab[0, k, 0] * ap[rows, k, 1] - ab[0, k, 1] * ap[rows, k, 0]
    lateral = np.sign(cross) * np.sqrt(dist2[rows, k])
    return s_out, lateral


def wrap_angle(angle):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def rotation(theta: float) -> np.ndarray:
    """2x2 counter-clockwise rotation matrix."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def hermite(p0: np.ndarray, h0: float, p1: np.ndarray, h1: float, spacing: float = 1.0) -> np.ndarray:
    """Cubic Hermite curve from pose (p0, h0) to (p1, h1), tangents scaled to the chord; ``(N, 2)``."""
    chord = float(np.linalg.norm(p1 - p0))
    n = max(int(np.ceil(chord * 1.3 / spacing)), 2) + 1
    u = np.linspace(0.0, 1.0, n)[:, None]
    t0 = chord * np.array([np.cos(h0), np.sin(h0)])
    t1 = chord * np.array([np.cos(h1), np.sin(h1)])
    h00, h10 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u
    h01, h11 = -2 * u**3 + 3 * u**2, u**3 - u**2
    return h00 * p0 + h10 * t0 + h01 * p1 + h11 * t1


def box_corners(x, y, heading, length, width) -> np.ndarray:
    """Corners ``(..., 4, 2)`` of oriented boxes (front-left, rear-left, rear-right, front-right)."""
    x, y, heading, length, width = np.broadcast_arrays(*[np.asarray(v, dtype=np.float64) for v in (x, y, heading, length, width)])
    c, s = np.cos(heading), np.sin(heading)
    local = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])
    lx = local[:, 0] * length[..., None]
    ly = local[:, 1] * width[..., None]
    gx = x[..., None] + c[..., None] * lx - s[..., None] * ly
    gy = y[..., None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([gx, gy], axis=-1)
