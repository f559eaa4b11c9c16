"""Shared small synthetic dataset for the tests of navsim_ext.synthetic (generated once per test process)."""
from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import tempfile

from navsim_ext.synthetic.generator import GeneratorConfig, generate
from navsim_ext.synthetic.lidar import LidarPattern

SMALL_MAPS = ("synth-town-01", "synth-town-03")
_CACHE = {}


def small_config(out_dir: str, num_scenes: int = 6, seed: int = 11, **kw) -> GeneratorConfig:
    base = dict(out_dir=out_dir, num_scenes=num_scenes, seed=seed, image_size=(96, 54),
                lidar_pattern=LidarPattern(rings=16, azimuths=256), map_names=SMALL_MAPS, sensor_frames="history")
    base.update(kw)
    return GeneratorConfig(**base)


def small_dataset():
    """(config, metadata rows) of a 6-scene dataset in a temporary folder (one per process)."""
    if "data" not in _CACHE:
        out = tempfile.mkdtemp(prefix="synthetic_test_")
        atexit.register(shutil.rmtree, out, True)
        cfg = small_config(out)
        rows = generate(cfg, workers=1, progress=False)
        _CACHE["data"] = (cfg, rows)
    return _CACHE["data"]


def tree_hash(root: str) -> str:
    """sha256 over every file's relative path and bytes, in sorted order."""
    h = hashlib.sha256()
    for folder, dirs, files in os.walk(root):
        dirs.sort()
        for name in sorted(files):
            path = os.path.join(folder, name)
            h.update(os.path.relpath(path, root).encode())
            with open(path, "rb") as f:
                h.update(f.read())
    return h.hexdigest()
