"""Cross-check of ``navsim_ext.common.SceneLoader`` against the official NAVSIM v2 loader on the same files.

Runs the official ``navsim.common.dataloader.SceneLoader`` / ``navsim.common.dataclasses`` code (from a navsim
checkout) with nuPlan's real ``TrajectorySampling`` and ``LidarPointCloud`` (from a nuplan-devkit checkout) and
real ``pyquaternion``; only nuPlan's map factory, map/observation types and navsim's metric-cache module are
stubbed (they are not used by scene loading). Both loaders read a generated OpenScene dataset
(``tests/_common_helpers.make_openscene_dataset``) under several ``SceneFilter`` settings and a mixed
``SensorConfig``; every scene's metadata, frames, ego statuses, annotations, camera images/parameters, LiDAR
clouds, future/history trajectories and agent inputs are compared. Writes
``bench/results/loader_official_crosscheck.json``.

    python bench/loader_official_crosscheck.py --navsim PATH --nuplan PATH [--pyquaternion-path DIR]

PATH is a checkout or a bare git directory (then ``git archive HEAD`` is used).
"""
from __future__ import annotations

import argparse
import io
import json
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
NAVSIM_PATHS = ["navsim/__init__.py", "navsim/common", "navsim/planning/simulation/planner/pdm_planner/utils"]
NUPLAN_PATHS = ["nuplan/database/utils", "nuplan/planning/simulation/trajectory/trajectory_sampling.py"]
STUBS = {
    "nuplan/common/actor_state/state_representation.py":
        "from dataclasses import dataclass\n@dataclass\nclass StateSE2:\n    x: float\n    y: float\n    heading: float\n",
    "nuplan/common/maps/abstract_map.py": "class AbstractMap: pass\n",
    "nuplan/common/maps/maps_datatypes.py": "class TrafficLightStatuses: pass\n",
    "nuplan/common/maps/nuplan_map/map_factory.py": "def get_maps_api(root, version, name): return None\n",
    "nuplan/database/maps_db/gpkg_mapsdb.py":
        "MAP_LOCATIONS = {'us-nv-las-vegas-strip', 'us-pa-pittsburgh-hazelwood', 'us-ma-boston', 'sg-one-north'}\n",
    "nuplan/planning/simulation/observation/observation_type.py": "class DetectionsTracks: pass\n",
    "navsim/planning/metric_caching/metric_cache.py": "class MetricCache: pass\n",
}


def _export(source: Path, paths, target: Path) -> None:
    if (source / paths[0]).exists():
        for rel in paths:
            src, dst = source / rel, target / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            (shutil.copytree if src.is_dir() else shutil.copy)(src, dst)
        return
    blob = subprocess.run(["git", "--git-dir", str(source), "archive", "HEAD", *paths], check=True,
                          capture_output=True).stdout
    tarfile.open(fileobj=io.BytesIO(blob)).extractall(target)


def _stub_tree(navsim: Path, nuplan: Path, root: Path) -> None:
    _export(navsim, NAVSIM_PATHS, root)
    _export(nuplan, NUPLAN_PATHS, root)
    for rel, text in STUBS.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    for folder in list((root / "navsim").rglob("*")) + list((root / "nuplan").rglob("*")) + [root / "navsim", root / "nuplan"]:
        if folder.is_dir() and not (folder / "__init__.py").exists():
            (folder / "__init__.py").write_text("")


def _same(a, b, exact=True) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    return bool(np.array_equal(a, b)) if exact else bool(np.allclose(a, b, rtol=0, atol=1e-9))


def _compare(official_loader, our_loader, stats) -> None:
    cams = ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0")
    for token in official_loader.tokens:
        sa, sb = official_loader.get_scene_from_token(token), our_loader.get_scene_from_token(token)
        assert vars(sa.scene_metadata) == vars(sb.scene_metadata), token
        assert len(sa.frames) == len(sb.frames)
        for fa, fb in zip(sa.frames, sb.frames):
            assert (fa.token, fa.timestamp, fa.roadblock_ids, fa.traffic_lights) == (
                fb.token, fb.timestamp, fb.roadblock_ids, fb.traffic_lights)
            for field in ("ego_pose", "ego_velocity", "ego_acceleration", "driving_command"):
                assert _same(getattr(fa.ego_status, field), getattr(fb.ego_status, field)), (token, field)
            for field in ("boxes", "velocity_3d", "names"):
                assert _same(getattr(fa.annotations, field), getattr(fb.annotations, field)), (token, field)
            for cam in cams:
                ca, cb = getattr(fa.cameras, cam), getattr(fb.cameras, cam)
                for field in ("image", "sensor2lidar_rotation", "sensor2lidar_translation", "intrinsics", "distortion"):
                    assert _same(getattr(ca, field), getattr(cb, field)), (token, cam, field)
                assert ca.camera_path == cb.camera_path
                stats["images"] += ca.image is not None
            assert _same(fa.lidar.lidar_pc, fb.lidar.lidar_pc) and fa.lidar.lidar_path == fb.lidar.lidar_path
            stats["clouds"] += fa.lidar.lidar_pc is not None
        for method in ("get_future_trajectory", "get_history_trajectory"):
            ta, tb = getattr(sa, method)(), getattr(sb, method)()
            assert ta.poses.dtype == tb.poses.dtype and _same(ta.poses, tb.poses, exact=False), (token, method)
            stats["max_trajectory_diff"] = max(stats["max_trajectory_diff"], float(np.abs(ta.poses - tb.poses).max()))
            assert (ta.trajectory_sampling.num_poses, ta.trajectory_sampling.interval_length) == (
                tb.trajectory_sampling.num_poses, tb.trajectory_sampling.interval_length)
        pairs = ((official_loader.get_agent_input_from_token(token), our_loader.get_agent_input_from_token(token)),
                 (sa.get_agent_input(), sb.get_agent_input()))
        for ia, ib in pairs:
            for xa, xb in zip(ia.ego_statuses, ib.ego_statuses):
                assert xa.ego_pose.dtype == xb.ego_pose.dtype and _same(xa.ego_pose, xb.ego_pose, exact=False)
                stats["max_agent_pose_diff"] = max(stats["max_agent_pose_diff"],
                                                   float(np.abs(xa.ego_pose - xb.ego_pose).max()))
                assert _same(xa.ego_velocity, xb.ego_velocity) and _same(xa.driving_command, xb.driving_command)
            for ca, cb in zip(ia.cameras, ib.cameras):
                assert all(_same(getattr(ca, c).image, getattr(cb, c).image) for c in cams)
            for la, lb in zip(ia.lidars, ib.lidars):
                assert _same(la.lidar_pc, lb.lidar_pc)
        stats["scenes"] += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--navsim", type=Path, required=True, help="navsim checkout or bare git dir")
    parser.add_argument("--nuplan", type=Path, required=True, help="nuplan-devkit checkout or bare git dir")
    parser.add_argument("--pyquaternion-path", default=None, help="extra sys.path entry holding pyquaternion")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "loader_official_crosscheck.json")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="loader_crosscheck_"))
    _stub_tree(args.navsim, args.nuplan, work / "src")
    sys.path[:0] = [str(work / "src")] + ([args.pyquaternion_path] if args.pyquaternion_path else []) + [
        str(REPO), str(REPO / "tests")]
    from _common_helpers import make_openscene_dataset

    import navsim.common.dataclasses as official
    import navsim.common.dataloader as official_dataloader
    import navsim_ext.common as ours

    data = make_openscene_dataset(work / "data", num_logs=3, frames_per_log=30)
    first_log_tokens = [frame["token"] for frame in data["frames"][data["log_names"][0]][::2]]
    filters = [{}, {"frame_interval": 1}, {"frame_interval": 3, "has_route": False},
               {"num_history_frames": 2, "num_future_frames": 6}, {"frame_interval": 1, "log_names": data["log_names"][1:]},
               {"frame_interval": 1, "tokens": first_log_tokens}]

    def sensor_config(module):
        return module.SensorConfig(cam_f0=[3], cam_l0=True, cam_l1=False, cam_l2=False, cam_r0=[1, 3], cam_r1=False,
                                   cam_r2=False, cam_b0=[0], lidar_pc=[2, 3])

    stats = {"scenes": 0, "images": 0, "clouds": 0, "max_trajectory_diff": 0.0, "max_agent_pose_diff": 0.0}
    runs = []
    for kwargs in filters:
        official_loader = official_dataloader.SceneLoader(data["data_path"], data["sensor_path"],
                                                          official.SceneFilter(**kwargs), sensor_config=sensor_config(official))
        our_loader = ours.SceneLoader(data["data_path"], data["sensor_path"], ours.SceneFilter(**kwargs),
                                      sensor_config=sensor_config(ours))
        assert sorted(official_loader.tokens) == sorted(our_loader.tokens), kwargs
        _compare(official_loader, our_loader, stats)
        runs.append({"filter": {k: (v if k != "tokens" else f"{len(v)} tokens") for k, v in kwargs.items()},
                     "scenes": len(our_loader), "same_token_order": official_loader.tokens == our_loader.tokens})
        print(runs[-1])
    result = {"identical": True, **stats, "runs": runs,
              "note": "token order differs only where the filesystem lists log files unsorted (ours: sorted)"}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "runs"}, indent=2))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
