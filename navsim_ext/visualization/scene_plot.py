"""One PNG per scene: the front camera trio on top (when loaded), the bird's-eye view below."""
from __future__ import annotations

import os
from typing import Dict, Optional

import numpy as np

from navsim_ext.visualization.bev import draw_bev

CAMERA_ROW = ("cam_l0", "cam_f0", "cam_r0")
CAMERA_MOSAIC = (("cam_l0", "cam_f0", "cam_r0", "cam_r1"), ("cam_l1", "cam_l2", "cam_b0", "cam_r2"))


def _camera_images(scene, frame_index: int):
    cams = scene.frames[frame_index].cameras
    out = []
    for name in CAMERA_ROW:
        cam = getattr(cams, name, None) if cams is not None else None
        out.append(None if cam is None or cam.image is None else np.asarray(cam.image))
    return out


def plot_scene(scene, path: str, trajectories: Optional[Dict[str, np.ndarray]] = None, radius: float = 40.0,
               dpi: int = 110) -> str:
    """Write ``path`` (PNG): cameras (if the scene was loaded with them) + BEV with optional extra trajectories."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = scene.scene_metadata.num_history_frames - 1
    images = _camera_images(scene, idx)
    have_cams = any(img is not None for img in images)
    if have_cams:
        fig = plt.figure(figsize=(12, 11))
        grid = fig.add_gridspec(2, 3, height_ratios=[1, 3.2], hspace=0.12, wspace=0.02)
        for k, (name, img) in enumerate(zip(CAMERA_ROW, images)):
            ax = fig.add_subplot(grid[0, k])
            if img is not None:
                ax.imshow(img)
            ax.set_title(name.upper(), fontsize=8)
            ax.axis("off")
        ax_bev = fig.add_subplot(grid[1, :])
    else:
        fig, ax_bev = plt.subplots(figsize=(8, 10))
    draw_bev(ax_bev, scene, trajectories, radius)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_cameras(scene, path: str, frame_index: Optional[int] = None, scale: float = 1.0) -> str:
    """Write all eight camera images of a frame (default: the current one) as one labelled 2x4 mosaic PNG,
    resized by ``scale``."""
    import cv2

    idx = scene.scene_metadata.num_history_frames - 1 if frame_index is None else frame_index
    cams = scene.frames[idx].cameras
    rows = []
    for names in CAMERA_MOSAIC:
        tiles = []
        for name in names:
            img = getattr(cams, name).image
            if img is None:
                raise ValueError(f"scene {scene.scene_metadata.initial_token}: camera {name} was not loaded")
            tile = cv2.cvtColor(np.asarray(img), cv2.COLOR_RGB2BGR)
            text = max(tile.shape[0] / 360.0, 0.5)
            cv2.putText(tile, name.upper(), (int(8 * text), int(24 * text)), cv2.FONT_HERSHEY_SIMPLEX,
                        0.6 * text, (255, 255, 255), max(int(2 * text), 1), cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.concatenate(tiles, axis=1))
    mosaic = np.concatenate(rows, axis=0)
    if scale != 1.0:
        mosaic = cv2.resize(mosaic, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    cv2.imwrite(path, mosaic)
    return path
