"""PNG pictures of PIE's inputs and outputs (matplotlib, Agg backend).

Plot coordinates follow ``navsim_ext.visualization``: ego x (forward) points up, ego y (left) points left.
* :func:`plot_training_sample` - from tensors only (training callback): camera strip, LiDAR BEV with the GT,
  predicted and candidate trajectories, BEV semantic target and predicted classes.
* :func:`plot_pie_prediction` - for a loaded scene (visualisation CLI, the paper's Fig. 5-6 in spirit): map,
  annotated agents, predicted boxes with velocity arrows, the selected anchor set, the candidates coloured by
  score, the chosen trajectory, the ground truth, plus the camera strip.
"""
from __future__ import annotations

import os
from typing import Any, Dict, Optional

import numpy as np

from pie_agent.ground_projection import GROUND_KEY

BEV_PALETTE = np.array([[255, 255, 255], [160, 160, 160], [214, 196, 150], [250, 250, 120], [255, 127, 14],
                        [31, 119, 180], [214, 39, 40]], dtype=np.uint8)  # background, road, walkway, ... pedestrian
ACTION_NAMES = ("left", "straight", "right")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def to_plot(xy: np.ndarray) -> np.ndarray:
    """Ego (x forward, y left) -> plot (right, up)."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([-xy[..., 1], xy[..., 0]], axis=-1)


def camera_image(camera_feature: np.ndarray) -> np.ndarray:
    """(3, H, W) float in [0, 1] -> (H, W, 3) for imshow."""
    return np.clip(np.transpose(np.asarray(camera_feature), (1, 2, 0)), 0.0, 1.0)


def color_classes(class_map: np.ndarray) -> np.ndarray:
    """(H, W) class ids -> (H, W, 3) uint8 colours (unknown ids grey)."""
    ids = np.clip(np.asarray(class_map).astype(np.int64), 0, len(BEV_PALETTE) - 1)
    return BEV_PALETTE[ids]


def _draw_trajectories(ax, predictions: Dict[str, Any], ground_truth: Optional[np.ndarray]) -> None:
    candidates = predictions.get("trajectory_candidates")
    scores = predictions.get("trajectory_scores")
    if candidates is not None:
        order = np.argsort(scores) if scores is not None else range(len(candidates))
        weights = 1.0 / (1.0 + np.exp(-np.asarray(scores))) if scores is not None else np.ones(len(candidates))
        vetoed = np.asarray(predictions.get("trajectory_vetoed", np.zeros(len(candidates)))) > 0.5
        for k in order:
            line = to_plot(candidates[k][:, :2])
            ax.plot(line[:, 0], line[:, 1], "-", color=(0.2, 0.4, 0.9), alpha=0.15 + 0.75 * float(weights[k]),
                    lw=0.8, zorder=11, label="candidates (alpha = score)" if k == order[-1] else None)
        for n, k in enumerate(np.flatnonzero(vetoed)):  # PIEConfig.collision_veto: these hit PIE's own boxes
            line = to_plot(candidates[k][:, :2])
            ax.plot(line[:, 0], line[:, 1], "--", color="#d62728", alpha=0.8, lw=0.9, zorder=11,
                    label="vetoed: collides with PIE's boxes" if n == 0 else None)
    if ground_truth is not None:
        gt = to_plot(np.asarray(ground_truth)[:, :2])
        ax.plot(gt[:, 0], gt[:, 1], "o-", color="#2ca02c", ms=3, lw=1.8, zorder=12, label="ground truth")
    if "trajectory" in predictions:
        chosen = to_plot(np.asarray(predictions["trajectory"])[:, :2])
        ax.plot(chosen[:, 0], chosen[:, 1], "o-", color="#e377c2", ms=3, lw=2.0, zorder=13, label="PIE")


def _action_text(predictions: Dict[str, Any]) -> str:
    if "action_logits" not in predictions:
        return ""
    logits = np.asarray(predictions["action_logits"], dtype=np.float64)
    probs = np.exp(logits - logits.max())
    probs /= probs.sum()
    return "A-Head: " + ", ".join(f"{n} {p:.2f}" for n, p in zip(ACTION_NAMES, probs))


def ground_image(ground: Any) -> np.ndarray:
    """(4, R, R) uint8 ground projection (rows = x, columns = y) -> (R, R, 3) uint8 for ``imshow(origin="lower")``
    with left on the left; cells no camera sees are white."""
    ground = np.asarray(ground)
    image = ground[:3].transpose(1, 2, 0)[:, ::-1].copy()
    image[ground[3][:, ::-1] == 0] = 255
    return image


def plot_training_sample(features: Dict[str, Any], targets: Dict[str, Any], predictions: Dict[str, Any],
                         path: str, title: str = "", radius: float = 32.0) -> str:
    """One sample (no batch axis): camera strip; LiDAR + trajectories; BEV target; BEV prediction -> PNG."""
    plt = _pyplot()
    fig = plt.figure(figsize=(13, 8))
    grid = fig.add_gridspec(2, 3, height_ratios=[1, 2.2], hspace=0.25, wspace=0.15)
    ax_cam = fig.add_subplot(grid[0, :])
    if "camera_feature" in features:
        ax_cam.imshow(camera_image(features["camera_feature"]))
    ax_cam.set_title(f"{title}  camera l0 | f0 | r0   {_action_text(predictions)}", fontsize=9)
    ax_cam.axis("off")

    ax_lidar = fig.add_subplot(grid[1, 0])
    extent = [-radius, radius, -radius, radius]
    ground = features.get(GROUND_KEY)  # config.ground_projection: camera colours on the ground, under it
    if ground is not None:
        ax_lidar.imshow(ground_image(ground), origin="lower", extent=extent)
    if "lidar_feature" in features:
        lidar = np.asarray(features["lidar_feature"])[0]  # rows = x, columns = y (flipped: left is left)
        if ground is not None:
            lidar = np.ma.masked_where(lidar <= 0, lidar)
        ax_lidar.imshow(lidar[:, ::-1], origin="lower", cmap="Greys", extent=extent, vmin=0, vmax=1)
    _draw_trajectories(ax_lidar, predictions, targets.get("trajectory"))
    ax_lidar.set_title("LiDAR BEV" + (" on the ground projection" if ground is not None else "") + " + trajectories",
                       fontsize=9)
    ax_lidar.legend(loc="lower right", fontsize=7)
    for column, (name, source) in enumerate((("BEV semantic target", targets.get("bev_semantic_map")),
                                             ("BEV semantic prediction", predictions.get("bev_semantic_map")))):
        ax = fig.add_subplot(grid[1, column + 1])
        if source is not None:
            source = np.asarray(source)
            class_map = source.argmax(0) if source.ndim == 3 else source
            ax.imshow(color_classes(class_map)[:, ::-1], origin="lower")
        ax.set_title(name, fontsize=9)
        ax.set_xticks([])  # keep the frame: background pixels are white
        ax.set_yticks([])
    return _save(fig, path)


def _save(fig, path: str) -> str:
    plt = _pyplot()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path


def draw_predicted_agents(ax, predictions: Dict[str, Any], threshold: float = 0.5, prefix: str = "",
                           colour: str = "#ff7f0e", label: str = "agent head") -> None:
    """Confident boxes (dashed) and 1 s velocity arrows of the agent head, or of the dense vehicle head
    (``prefix="dense_"``)."""
    from navsim_ext.visualization.bev import box_polygon
    from matplotlib.patches import Polygon as MplPolygon

    states, logits = predictions.get(f"{prefix}agent_states"), predictions.get(f"{prefix}agent_labels")
    if states is None or logits is None:
        return
    velocities = predictions.get(f"{prefix}agent_velocities")
    shown = 1.0 / (1.0 + np.exp(-np.asarray(logits, dtype=np.float64))) > threshold
    for count, index in enumerate(np.flatnonzero(shown)):
        x, y, heading, length, width = (float(v) for v in states[index][:5])
        ax.add_patch(MplPolygon(to_plot(box_polygon(x, y, heading, length, width)), closed=True, fill=False,
                                edgecolor=colour, lw=1.2, ls="--", zorder=14, label=label if count == 0 else None))
        if velocities is not None:
            start, end = to_plot(np.array([[x, y], [x + velocities[index][0], y + velocities[index][1]]]))
            ax.annotate("", xy=end, xytext=start, zorder=15,
                        arrowprops=dict(arrowstyle="->", color=colour, lw=1.4))


def plot_pie_prediction(scene, predictions: Dict[str, Any], path: str, radius: float = 40.0,
                        ground_radius: float = 32.0) -> str:
    """Scene BEV (map, agents, history, GT) + PIE's anchors, candidates, choice, boxes and velocities -> PNG.
    ``ground_radius``: half-size of the ground projection's frame (``PIEConfig.bev_radius``), drawn when the
    predictions carry ``feature/ground_feature``."""
    from navsim_ext.visualization.bev import draw_bev

    plt = _pyplot()
    fig = plt.figure(figsize=(12, 13))
    grid = fig.add_gridspec(2, 1, height_ratios=[1, 4.0], hspace=0.08)
    ground = predictions.get(f"feature/{GROUND_KEY}")
    if ground is not None:  # config.ground_projection: the camera colours on the ground beside the strip
        top = grid[0].subgridspec(1, 2, width_ratios=[4, 1], wspace=0.05)
        ax_cam, ax_ground = fig.add_subplot(top[0]), fig.add_subplot(top[1])
        r, image = ground_radius, ground_image(ground)
        ax_ground.imshow(image[image.shape[0] // 2:], origin="lower", extent=[-r, r, 0, r])  # the front cameras' half
        ax_ground.set_title("ground projection (front half)", fontsize=9)
        ax_ground.axis("off")
    else:
        ax_cam = fig.add_subplot(grid[0])
    camera = predictions.get("feature/camera_feature")
    if camera is not None:
        ax_cam.imshow(camera_image(camera))
    anchor_set = predictions.get("anchor_set")
    set_name = ACTION_NAMES[int(anchor_set)] if anchor_set is not None and 0 <= int(anchor_set) < 3 else "-"
    ax_cam.set_title(f"camera l0 | f0 | r0    anchor set: {set_name}    {_action_text(predictions)}", fontsize=9)
    ax_cam.axis("off")
    ax = fig.add_subplot(grid[1])
    draw_bev(ax, scene, None, radius)
    anchors = predictions.get("anchors")
    if anchors is not None:
        for k, anchor in enumerate(np.asarray(anchors)):
            line = to_plot(anchor[:, :2])
            ax.plot(line[:, 0], line[:, 1], ":", color="#444444", lw=0.9, zorder=10,
                    label=f"anchors ({set_name})" if k == 0 else None)
    _draw_trajectories(ax, predictions, None)
    draw_predicted_agents(ax, predictions)
    draw_predicted_agents(ax, predictions, prefix="dense_", colour="#17becf", label="dense vehicle head")
    ax.legend(loc="lower right", fontsize=7)
    return _save(fig, path)


__all__ = ["plot_training_sample", "plot_pie_prediction", "draw_predicted_agents", "color_classes", "camera_image",
           "ground_image", "to_plot"]
