"""Shared fixtures of the PIE-agent tests: one small synthetic world per test process (maps + sensors)."""
from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

from navsim_ext.common.map_api import clear_map_cache
from navsim_ext.compat import SceneFilter, SceneLoader

TINY = {"preset": "tiny"}


@functools.lru_cache(maxsize=None)
def synthetic_world(num_scenes: int = 2, seed: int = 1) -> Path:
    """Generate ``num_scenes`` one-scene logs (128x72 images, LiDAR, maps) once per process; removed at exit."""
    from navsim_ext.synthetic.generator import GeneratorConfig, generate

    root = Path(tempfile.mkdtemp(prefix="pie_agent_world_"))
    atexit.register(shutil.rmtree, str(root), True)
    generate(GeneratorConfig(out_dir=str(root), num_scenes=num_scenes, seed=seed, image_size=(128, 72)),
             progress=False)
    return root


def use_world_maps(monkeypatch, root: Path) -> None:
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(root / "maps"))
    clear_map_cache()


def world_loader(root: Path, sensor_config, num_future_frames: int = 10) -> SceneLoader:
    scene_filter = SceneFilter(num_history_frames=4, num_future_frames=num_future_frames, frame_interval=1,
                               has_route=False)
    return SceneLoader(root / "navsim_logs" / "synthetic", root / "sensor_blobs" / "synthetic", scene_filter,
                       sensor_config=sensor_config)
