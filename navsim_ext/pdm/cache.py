"""The scorer's own metric-cache representation (plain numpy arrays), its file format and NAVSIM's cache loader.

``load_metric_cache(path)`` reads either an official navsim ``metric_cache.pkl`` (v2 or v1.1, through the restricted
reader of :mod:`navsim_ext.pdm.official_reader`) or our own format: an lzma-compressed pickle (protocol 4) of a plain
dict ``{"format": OWN_FORMAT, "schema_version": 1, <MetricCache field>: value, ...}`` whose values are numpy arrays,
lists of str, ints/floats/None, and polygons as ISO WKB ``bytes`` (``shapely.to_wkb``); the same restricted unpickler
reads it, so it can never run code either. ``save_metric_cache`` writes it. Field meanings: :class:`MetricCache`.
"""
from __future__ import annotations

import lzma
import os
import pickle
from dataclasses import dataclass, field, fields
from typing import Any, Dict, Iterator, List, Optional

import numpy as np
import shapely

from navsim_ext.pdm.official_convert import CacheFormatError, convert_official
from navsim_ext.pdm.official_reader import StandIn, load_restricted

OWN_FORMAT = "navsim_ext.pdm.metric_cache"
SCHEMA_VERSION = 1
_POLYGON_FIELDS = ("red_light_polygons", "map_polygons")


@dataclass
class MetricCache:
    """Everything the PDM scorer reads about one scene. Global map frame (m, rad), times in integer µs.

    T = observation frames at 0.1 s from t0 (41 in v2, 51 in v1.1), K = tracks, R = red-light lane connectors,
    P = drivable-map polygons, M = PDM-Closed reference poses, N = centerline points.
    """

    version: str  # "v2" or "v1" (which official rules apply)
    token: str
    log_name: str
    t0_us: int
    scene_type: int  # 0 ORIGINAL (has a human trajectory -> human filter), 1 SYNTHETIC
    ego_state: np.ndarray  # (11,) StateIndex row at t0 (rear axle)
    ego_box_corners: np.ndarray  # (4, 2) ego footprint at t0, FL, RL, RR, FR (log replay removes tracks touching it)
    reference_times_us: np.ndarray  # (M,) int64, PDM-Closed reference time stamps
    reference_poses: np.ndarray  # (M, 3) rear-axle x, y, heading of the PDM-Closed reference
    human_poses: Optional[np.ndarray]  # (8, 3) logged human future in the t0 rear-axle frame at 0.5 s, or None
    past_human_times_us: Optional[np.ndarray]  # (H,) int64, t0-1.5 s ... t0 (v2 only)
    past_human_states: Optional[np.ndarray]  # (H, 11) logged ego states (v2 only)
    object_tokens: List[str]  # (K,) track tokens
    object_types: np.ndarray  # (K,) TrackedObjectType of the first-seen object (0..2 agents, 3..6 static)
    object_is_agent: np.ndarray  # (K,) bool, first-seen object is an Agent (else StaticObject: always "stopped")
    object_first_speed: np.ndarray  # (K,) |velocity| of the first-seen object (m/s)
    object_first_seen_us: np.ndarray  # (K,) int64 metadata time stamp of the first-seen frame
    object_present: np.ndarray  # (T, K) bool
    object_corners: np.ndarray  # (T, K, 4, 2) box corners FL, RL, RR, FR (NaN where absent)
    red_light_tokens: List[str]  # (R,) "red_light_<lane connector id>"
    red_light_polygons: np.ndarray  # (R,) object array of shapely Polygons
    red_light_active: np.ndarray  # (T, R) bool, the light is red in that frame
    map_tokens: List[str]  # (P,) map object ids
    map_types: np.ndarray  # (P,) SemanticMapLayer values (ROADBLOCK 17, LANE 0, LANE_CONNECTOR 11, ...)
    map_polygons: np.ndarray  # (P,) object array of shapely Polygons
    route_lane_ids: List[str]  # on-route lane / lane-connector ids
    centerline: np.ndarray  # (N, 3) route centerline x, y, heading
    source: str = ""  # where it was loaded from (for error messages)
    collided_track_ids: List[str] = field(default_factory=list)  # v1.1: tracks NC/TTC ignore from the start
    _derived: Dict[str, Any] = field(default_factory=dict, repr=False, compare=False)  # scorer's per-scene cache

    @property
    def num_frames(self) -> int:
        return int(self.object_present.shape[0])

    @property
    def t0_s(self) -> float:
        return self.t0_us * 1e-6

    @property
    def has_human(self) -> bool:
        return self.human_poses is not None

    def validate(self) -> "MetricCache":
        """Check shapes and versions; raises ``CacheFormatError`` naming the source and the problem."""
        where = self.source or self.token or "<metric cache>"

        def need(ok: bool, what: str) -> None:
            if not ok:
                raise CacheFormatError(f"{where}: {what}")

        need(self.version in ("v1", "v2"), f"unknown version {self.version!r}")
        need(self.ego_state.shape == (11,), f"ego_state shape {self.ego_state.shape} != (11,)")
        need(np.all(np.isfinite(self.ego_state)), "ego_state has non-finite values")
        need(self.reference_poses.ndim == 2 and self.reference_poses.shape[1] == 3, "reference_poses not (M, 3)")
        need(len(self.reference_times_us) == len(self.reference_poses) >= 2, "reference needs >= 2 time-stamped poses")
        need(self.human_poses is None or self.human_poses.shape[-1] == 3, "human_poses not (8, 3)")
        t, k = self.object_present.shape
        need(self.object_corners.shape == (t, k, 4, 2), f"object_corners shape {self.object_corners.shape}")
        need(len(self.object_tokens) == k == len(self.object_types), "object table lengths differ")
        need(self.red_light_active.shape == (t, len(self.red_light_tokens)), "red_light_active shape")
        need(len(self.map_tokens) == len(self.map_types) == len(self.map_polygons), "drivable map lengths differ")
        need(self.centerline.ndim == 2 and len(self.centerline) >= 2, "centerline needs >= 2 points")
        need(t >= 41, f"observation has {t} frames, the scorer needs >= 41")
        return self


def _to_own_dict(cache: MetricCache) -> Dict[str, Any]:
    out: Dict[str, Any] = {"format": OWN_FORMAT, "schema_version": SCHEMA_VERSION}
    for f in fields(MetricCache):
        if f.name.startswith("_") or f.name == "source":
            continue
        value = getattr(cache, f.name)
        if f.name in _POLYGON_FIELDS:
            value = [shapely.to_wkb(p) for p in value]
        out[f.name] = value
    return out


def _from_own_dict(data: Dict[str, Any], source: str) -> MetricCache:
    if data.get("schema_version") != SCHEMA_VERSION:
        raise CacheFormatError(f"{source}: schema_version {data.get('schema_version')!r} != {SCHEMA_VERSION}")
    kwargs = {}
    for f in fields(MetricCache):
        if f.name.startswith("_") or f.name == "source":
            continue
        if f.name not in data and f.name == "collided_track_ids":
            continue
        if f.name not in data:
            raise CacheFormatError(f"{source}: own-format metric cache lacks field '{f.name}'")
        value = data[f.name]
        if f.name in _POLYGON_FIELDS:
            value = np.array([shapely.from_wkb(b) for b in value] + [None], dtype=object)[:-1]
        kwargs[f.name] = value
    return MetricCache(source=source, **kwargs)


def save_metric_cache(cache: MetricCache, path: "str | os.PathLike") -> None:
    """Write ``cache`` in our own format (lzma pickle of a plain dict, see module docstring)."""
    payload = pickle.dumps(_to_own_dict(cache), protocol=4)
    with open(os.fspath(path), "wb") as handle:
        handle.write(lzma.compress(payload, preset=0))


def metric_cache_from_official(obj: Any, source: str = "") -> MetricCache:
    """Convert an already unpickled official (stand-in) object graph."""
    return MetricCache(**convert_official(obj, source)).validate()


def load_metric_cache(path: "str | os.PathLike") -> MetricCache:
    """Load an official navsim metric cache (v2 / v1.1) or one in our own format; never executes pickled code."""
    source = os.fspath(path)
    obj = load_restricted(source)
    if isinstance(obj, StandIn):
        return metric_cache_from_official(obj, source)
    if isinstance(obj, dict) and obj.get("format") == OWN_FORMAT:
        return _from_own_dict(obj, source).validate()
    raise CacheFormatError(f"{source}: neither an official MetricCache nor a '{OWN_FORMAT}' file "
                           f"(top-level {type(obj).__name__})")


class MetricCacheLoader:
    """NAVSIM's ``MetricCacheLoader`` over ``<cache_path>/metadata/*.csv`` (header + one cache path per line).

    Tokens are the second-to-last path component; relative paths are taken relative to ``cache_path``.
    """

    def __init__(self, cache_path: "str | os.PathLike", file_name: str = "metric_cache.pkl"):
        self._cache_path = os.fspath(cache_path)
        self._file_name = file_name
        metadata_dir = os.path.join(self._cache_path, "metadata")
        if not os.path.isdir(metadata_dir):
            raise FileNotFoundError(f"{self._cache_path}: no metadata/ folder with a cache index CSV")
        csvs = sorted(f for f in os.listdir(metadata_dir) if f.endswith(".csv"))
        if not csvs:
            raise FileNotFoundError(f"{metadata_dir}: no *.csv metadata file")
        self.metric_cache_paths: Dict[str, str] = {}
        for name in csvs:  # navsim reads the first CSV only; several nodes' CSVs are merged here
            with open(os.path.join(metadata_dir, name)) as handle:
                for line in handle.read().splitlines()[1:]:
                    line = line.strip()
                    if line:
                        full = line if os.path.isabs(line) else os.path.join(self._cache_path, line)
                        self.metric_cache_paths[line.replace("\\", "/").split("/")[-2]] = full

    @property
    def tokens(self) -> List[str]:
        return list(self.metric_cache_paths)

    def __len__(self) -> int:
        return len(self.metric_cache_paths)

    def __getitem__(self, idx: int) -> MetricCache:
        return self.get_from_token(self.tokens[idx])

    def __iter__(self) -> Iterator[MetricCache]:
        for token in self.tokens:
            yield self.get_from_token(token)

    def get_from_token(self, token: str) -> MetricCache:
        if token not in self.metric_cache_paths:
            raise KeyError(f"token {token!r} not in the metric cache index of {self._cache_path}")
        return load_metric_cache(self.metric_cache_paths[token])
