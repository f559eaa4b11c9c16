"""Write our vector maps (e.g. a synthetic world's ``maps/``) as a nuPlan map root that nuplan-devkit reads.

Example::

    python -m navsim_ext.cli.export_nuplan_maps --maps data/synthetic/maps --out data/synthetic/nuplan_maps
    NUPLAN_MAPS_ROOT=data/synthetic/nuplan_maps python -c "from nuplan.common.maps.nuplan_map.map_factory import \\
        get_maps_api; print(get_maps_api('$NUPLAN_MAPS_ROOT', 'nuplan-maps-v1.0', 'us-nv-las-vegas-strip'))"

nuPlan knows four locations and NAVSIM asserts a scene's map name is one of them, so each map takes one: the
synthetic towns the city whose UTM zone their coordinates lie in, other maps the locations in sorted order, or
``--assign NAME=LOCATION``. Locations left over get empty maps (nuPlan opens all four). A lane followed directly by a
lane, which nuPlan's graph cannot hold, becomes a joint connector over that lane's last segment (the rare joint that
cannot be cut so is dropped and counted); see ``navsim_ext.maps.nuplan_export``.

``--logs DIR --logs-out DIR`` also writes copies of the log pickles of DIR with every frame's ``map_location``
renamed to its nuPlan location and the ids a frame holds (route ``roadblock_ids``, the connectors of
``traffic_lights``) translated to the export's fids, and the root gets our own map files under those names and ids:
a world that a real NAVSIM install (``OPENSCENE_DATA_ROOT``'s ``navsim_logs/<split>`` = the copies,
``NUPLAN_MAPS_ROOT`` = ``--out``) and this package's tools both read, on nuPlan's map API and on ours. Sensor blobs
are not copied (paths are relative to the sensor root, which stays the same).
"""
from __future__ import annotations

import argparse
import os
import pickle
import sys
from typing import Dict, List, Optional

from navsim_ext.maps.nuplan_export import (
    NUPLAN_LOCATIONS, NUPLAN_MAP_VERSION, default_assignment, export_nuplan_map_root, renumbered,
)
from navsim_ext.maps.vector_map import read_vector_map, save_vector_map
from navsim_ext.synthetic.layouts import NUPLAN_LOCATION_OF_TOWN


def map_names_in(folder: str) -> List[str]:
    """Map names of the ``<name>.json`` / ``<name>.json.gz`` files in ``folder``; SystemExit naming it if none."""
    if not os.path.isdir(folder):
        raise SystemExit(f"--maps {folder}: no such folder")
    names = sorted({f[: -len(ext)] for f in os.listdir(folder) for ext in (".json.gz", ".json") if f.endswith(ext)})
    if not names:
        raise SystemExit(f"--maps {folder}: no vector map files (<name>.json or <name>.json.gz) in it")
    return names


def parse_assignment(pairs: List[str], names: List[str]) -> Dict[str, str]:
    if not pairs:
        if all(n in NUPLAN_LOCATION_OF_TOWN for n in names):
            return {n: NUPLAN_LOCATION_OF_TOWN[n] for n in names}
        return default_assignment(names)
    out = {}
    for pair in pairs:
        name, sep, location = pair.partition("=")
        if not sep:
            raise SystemExit(f"--assign {pair!r}: expected NAME=LOCATION (LOCATION one of {list(NUPLAN_LOCATIONS)})")
        out[name] = location
    return out


def relabel_frame(frame: dict, location: str, blocks: Dict[str, int], connectors: Dict[str, int], where: str) -> None:
    """Rename the frame's map and translate the ids it holds to fids: route roadblocks (``blocks``: roadblocks and
    roadblock connectors) and signalled connectors (``connectors``)."""
    try:
        frame["roadblock_ids"] = [str(blocks[i]) for i in frame.get("roadblock_ids", [])]
        frame["traffic_lights"] = [(str(connectors[c]), red) for c, red in frame.get("traffic_lights", [])]
    except KeyError as err:
        raise SystemExit(f"{where}: id {err} is not in map {frame['map_location']!r}") from None
    frame["map_location"] = location


def relabel_logs(source: str, target: str, assignment: Dict[str, str], fids: Dict[str, dict]) -> int:
    """Copy every ``*.pkl`` log of ``source`` into ``target`` on nuPlan's names; returns the count.

    ``fids`` is ``{our map name: {layer: {our id: fid}}}`` (the export's id map): each frame's ``map_location``
    becomes its nuPlan location, and its ``roadblock_ids`` and ``traffic_lights`` the fids nuPlan's map knows."""
    if not os.path.isdir(source):
        raise SystemExit(f"--logs {source}: no such folder")
    if os.path.abspath(source) == os.path.abspath(target):
        raise SystemExit(f"--logs-out {target}: must differ from --logs (the originals are kept)")
    os.makedirs(target, exist_ok=True)
    tables = {name: ({**f["ROADBLOCK"], **f["ROADBLOCK_CONNECTOR"]}, f["LANE_CONNECTOR"]) for name, f in fids.items()}
    names = sorted(f for f in os.listdir(source) if f.endswith(".pkl"))
    for name in names:
        with open(os.path.join(source, name), "rb") as handle:
            frames = pickle.load(handle)  # NAVSIM's log format: a list of frame dicts (our own writer's files)
        for k, frame in enumerate(frames):
            where = f"{os.path.join(source, name)}: frame {k}"
            location = assignment.get(frame.get("map_location"))
            if location is None:
                raise SystemExit(f"{where} is on map {frame.get('map_location')!r}, which is not exported "
                                 f"(maps: {sorted(assignment)})")
            relabel_frame(frame, location, *tables[frame["map_location"]], where)
        with open(os.path.join(target, name), "wb") as handle:
            pickle.dump(frames, handle)
    return len(names)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m navsim_ext.cli.export_nuplan_maps", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", required=True, help="folder of vector map files (a synthetic world's maps/)")
    p.add_argument("--out", required=True, help="nuPlan map root to write (becomes NUPLAN_MAPS_ROOT)")
    p.add_argument("--assign", action="append", default=[], metavar="NAME=LOCATION",
                   help="put map NAME on nuPlan location LOCATION (repeatable; default: see above)")
    p.add_argument("--version", default="navsim-ext-synthetic", help="map version folder under each location")
    p.add_argument("--logs", help="folder of log pickles to copy with nuPlan location names (with --logs-out)")
    p.add_argument("--logs-out", help="where the renamed copies go, e.g. <world>/navsim_logs/<split>_nuplan")
    args = p.parse_args(argv)
    if bool(args.logs) != bool(args.logs_out):
        raise SystemExit("--logs and --logs-out go together")
    names = map_names_in(args.maps)
    assignment = parse_assignment(args.assign, names)
    maps = {n: read_vector_map(args.maps, n) for n in assignment}
    try:
        reports = export_nuplan_map_root(maps, args.out, assignment, version=args.version)
    except ValueError as err:
        raise SystemExit(f"export to {args.out}: {err}") from None
    print(f"{'location':28s} {'source map':16s} {'lanes':>6s} {'connectors':>10s} {'joints':>6s} {'areas':>6s} "
          f"{'dropped links':>13s}")
    for r in reports:
        areas = sum(r.rows[t] for t in ("intersections", "crosswalks", "walkways", "carpark_areas", "stop_polygons"))
        print(f"{r.location:28s} {r.source_map or '(empty)':16s} {r.rows['lanes_polygons']:6d} "
              f"{r.rows['lane_connectors'] - r.joint_connectors:10d} {r.joint_connectors:6d} {areas:6d} "
              f"{r.dropped_lane_to_lane_links:13d}")
    print(f"wrote {os.path.join(args.out, NUPLAN_MAP_VERSION + '.json')} and {len(reports)} map.gpkg files; "
          f"export NUPLAN_MAPS_ROOT={os.path.abspath(args.out)}")
    if args.logs:
        for r in reports:  # our map files too, on nuPlan's names and fids, so our tools read the renamed logs
            if r.source_map:
                save_vector_map(renumbered(maps[r.source_map], r.location, r.fids), args.out, compress=True)
        fids = {r.source_map: r.fids for r in reports if r.source_map}
        count = relabel_logs(args.logs, args.logs_out, assignment, fids)
        print(f"wrote {count} logs with nuPlan location names to {args.logs_out}, and our maps as "
              f"{', '.join(sorted(assignment.values()))} in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
