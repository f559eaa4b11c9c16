"""Resolving ``Scene.map_api`` from a map name (the one place that decides which map backend is used).

Order: (1) real nuPlan map through ``nuplan``'s ``get_maps_api`` when nuplan is installed and the name is a
nuPlan location and ``NUPLAN_MAPS_ROOT`` holds nuPlan's ``nuplan-maps-v1.0.json`` (the layout of NAVSIM's
``download_maps``: ``<root>/nuplan-maps-v1.0.json``, ``<root>/<location>/<version>/map.gpkg``); (2) our GPKG-free vector map
``navsim_ext.maps.load_vector_map(NUPLAN_MAPS_ROOT, map_name)``; (3) ``None`` when no root is set, the map
module is not importable, or the map file does not exist. Consumers that need a map call
:func:`require_map_api`, which raises :class:`MapUnavailableError` with the reason instead of failing on
``None``. Results are cached per (root, name): a map is loaded once per process, when the first scene needs it.
"""
from __future__ import annotations

import functools
import os
from typing import Any, Optional, Tuple

from navsim_ext.common.errors import MapUnavailableError

NUPLAN_MAP_VERSION = "nuplan-maps-v1.0"
NUPLAN_MAP_LOCATIONS = ("us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood", "us-ma-boston", "sg-one-north")
_why_unavailable: dict = {}


def is_nuplan_map_root(map_root: Optional[str]) -> bool:
    """Whether ``map_root`` holds nuPlan's ``nuplan-maps-v1.0.json`` (what ``GPKGMapsDB`` reads first)."""
    return bool(map_root) and os.path.isfile(os.path.join(map_root, NUPLAN_MAP_VERSION + ".json"))


def _nuplan_map(map_root: str, map_name: str) -> Optional[Any]:
    if map_name not in NUPLAN_MAP_LOCATIONS or not is_nuplan_map_root(map_root):
        return None
    try:
        from nuplan.common.maps.nuplan_map.map_factory import get_maps_api
    except ImportError:
        return None
    return get_maps_api(map_root, NUPLAN_MAP_VERSION, map_name)


@functools.lru_cache(maxsize=16)
def _load(map_root: Optional[str], map_name: str) -> Tuple[Optional[Any], str]:
    if not map_root:
        return None, "environment variable NUPLAN_MAPS_ROOT is not set"
    nuplan_map = _nuplan_map(map_root, map_name)
    if nuplan_map is not None:
        return nuplan_map, ""
    try:
        from navsim_ext.maps import load_vector_map
    except ImportError as err:
        return None, f"navsim_ext.maps is not importable ({err})"
    try:
        return load_vector_map(map_root, map_name), ""
    except FileNotFoundError as err:
        return None, f"no map file for {map_name!r} under {map_root} ({err})"


def resolve_map_api(map_name: str) -> Optional[Any]:
    """Map object for ``map_name`` from ``$NUPLAN_MAPS_ROOT``, or ``None`` (reason kept for :func:`require_map_api`)."""
    map_root = os.environ.get("NUPLAN_MAPS_ROOT")
    map_api, reason = _load(map_root, map_name)
    if map_api is None:
        _why_unavailable[map_name] = reason
    return map_api


def require_map_api(scene: Any) -> Any:
    """``scene.map_api``, or :class:`MapUnavailableError` naming the scene, the map and why it is missing."""
    if scene.map_api is not None:
        return scene.map_api
    name = scene.scene_metadata.map_name
    reason = _why_unavailable.get(name, "the scene was built without a map")
    raise MapUnavailableError(
        f"scene {scene.scene_metadata.initial_token} needs map {name!r} but none is available: {reason}"
    )


def clear_map_cache() -> None:
    """Forget loaded maps (tests, or after changing ``NUPLAN_MAPS_ROOT`` contents)."""
    _load.cache_clear()
    _why_unavailable.clear()
