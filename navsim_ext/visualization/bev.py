"""Bird's-eye view of a scene in the current ego frame (x forward = up, y left = left), with matplotlib."""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np
from matplotlib.patches import Polygon as MplPolygon

from navsim_ext.maps.queries import VectorMapAPI

MAP_STYLE = {  # layer -> (face colour, edge colour, z-order)
    "WALKWAYS": ("#d9d6cf", "none", 1), "CARPARK_AREA": ("#b9b9bd", "none", 1), "INTERSECTION": ("#9a9a9e", "none", 2),
    "LANE": ("#9a9a9e", "#b0b0b4", 2), "LANE_CONNECTOR": ("#a2a2a6", "none", 2), "CROSSWALK": ("#eeeeee", "#777777", 3),
    "STOP_LINE": ("#ffffff", "#333333", 3),
}
AGENT_COLORS = {"vehicle": "#1f77b4", "pedestrian": "#d62728", "bicycle": "#9467bd", "traffic_cone": "#ff7f0e",
                "barrier": "#8c564b", "czone_sign": "#ff9f1c", "generic_object": "#7f7f7f"}
EGO_LENGTH, EGO_WIDTH, EGO_REAR_AXLE_TO_CENTER = 5.176, 2.297, 1.461
TRAJ_COLORS = ("#e377c2", "#17becf", "#bcbd22", "#ff7f0e", "#8c564b", "#7f7f7f")


def to_plot(xy: np.ndarray) -> np.ndarray:
    """Ego-frame (x fwd, y left) -> plot (right, up) coordinates."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([-xy[..., 1], xy[..., 0]], axis=-1)


def global_to_local(xy: np.ndarray, pose: Sequence[float]) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(xy, dtype=np.float64) - np.asarray(pose[:2])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def box_polygon(x, y, heading, length, width) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    corners = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]) * [length, width]
    return np.stack([x + c * corners[:, 0] - s * corners[:, 1], y + s * corners[:, 0] + c * corners[:, 1]], axis=1)


def draw_map(ax, map_api, pose: Sequence[float], radius: float, red_connectors: Dict[str, bool]) -> None:
    """Map layers around ``pose`` (global); lane connectors with a signal are outlined red/green."""
    if not isinstance(map_api, VectorMapAPI):
        return
    layers = list(MAP_STYLE)
    found = map_api.get_proximal_map_objects(pose[:2], radius * 1.5, layers)
    for layer in layers:
        face, edge, z = MAP_STYLE[layer]
        for obj in found[layer]:
            ring = obj.polygon if layer in ("WALKWAYS", "CARPARK_AREA", "INTERSECTION", "CROSSWALK", "STOP_LINE") else \
                np.concatenate([obj.left_boundary, obj.right_boundary[::-1]])
            ax.add_patch(MplPolygon(to_plot(global_to_local(ring, pose)), closed=True, facecolor=face,
                                    edgecolor=edge, lw=0.4, zorder=z))
            if layer in ("LANE", "LANE_CONNECTOR"):
                line = to_plot(global_to_local(obj.centerline, pose))
                color, lw, style = "#c9d3df", 0.5, (0, (1, 3))  # centreline (not a painted marking)
                if obj.id in red_connectors:
                    color, lw, style = ("#e41a1c" if red_connectors[obj.id] else "#2ca02c"), 1.6, "-"
                ax.plot(line[:, 0], line[:, 1], color=color, lw=lw, ls=style, zorder=z + 0.5)


def draw_bev(ax, scene, trajectories: Optional[Dict[str, np.ndarray]] = None, radius: float = 40.0,
             frame_index: Optional[int] = None) -> None:
    """Draw the scene's current frame (or ``frame_index``) on ``ax``; ``trajectories``: name -> (N, >=2) ego frame."""
    n_hist = scene.scene_metadata.num_history_frames
    idx = n_hist - 1 if frame_index is None else frame_index
    frame = scene.frames[idx]
    pose = np.asarray(frame.ego_status.ego_pose, dtype=np.float64)
    ax.set_facecolor("#dfe9d8")
    draw_map(ax, scene.map_api, pose, radius, {lc: bool(red) for lc, red in frame.traffic_lights})
    anns = frame.annotations
    if anns is not None:
        for box, name, vel in zip(np.asarray(anns.boxes), list(anns.names), np.asarray(anns.velocity_3d)):
            poly = to_plot(box_polygon(box[0], box[1], box[6], box[3], box[4]))
            color = AGENT_COLORS.get(str(name), "#7f7f7f")
            ax.add_patch(MplPolygon(poly, closed=True, facecolor=color, edgecolor="black", lw=0.6, alpha=0.85, zorder=6))
            front = to_plot(np.array([[box[0], box[1]], [box[0] + np.cos(box[6]) * box[3] / 2,
                                                         box[1] + np.sin(box[6]) * box[3] / 2]]))
            ax.plot(front[:, 0], front[:, 1], color="black", lw=0.8, zorder=7)
            if np.hypot(vel[0], vel[1]) > 0.3:
                a = to_plot(np.array([box[:2], box[:2] + vel[:2] * 1.0]))
                ax.annotate("", xy=a[1], xytext=a[0], arrowprops=dict(arrowstyle="->", color=color, lw=1.0), zorder=7)
    ego = to_plot(box_polygon(EGO_REAR_AXLE_TO_CENTER, 0.0, 0.0, EGO_LENGTH, EGO_WIDTH))
    ax.add_patch(MplPolygon(ego, closed=True, facecolor="#2ca02c", edgecolor="black", lw=1.0, zorder=8))
    hist = scene.get_history_trajectory().poses
    hist_pl = to_plot(global_to_local(
        np.array([f.ego_status.ego_pose[:2] for f in scene.frames[:n_hist]]), pose))
    ax.plot(hist_pl[:, 0], hist_pl[:, 1], "o-", color="#555555", ms=3, lw=1.2, zorder=9, label="ego history")
    _ = hist
    if len(scene.frames) > n_hist:
        fut = to_plot(scene.get_future_trajectory().poses[:, :2])
        ax.plot(fut[:, 0], fut[:, 1], "o-", color="#2ca02c", ms=3, lw=1.8, zorder=9, label="human future")
    for k, (name, traj) in enumerate((trajectories or {}).items()):
        t = to_plot(np.asarray(traj)[:, :2])
        ax.plot(t[:, 0], t[:, 1], "o-", color=TRAJ_COLORS[k % len(TRAJ_COLORS)], ms=3, lw=1.6, zorder=10, label=name)
    ax.set_xlim(-radius, radius)
    ax.set_ylim(-radius * 0.5, radius * 1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("lateral [m] (left <-)")
    ax.set_ylabel("forward [m]")
    cmd = ["left", "straight", "right", "unknown"][int(np.argmax(frame.ego_status.driving_command))]
    speed = float(np.hypot(*frame.ego_status.ego_velocity[:2]))
    ax.set_title(f"{scene.scene_metadata.initial_token}  map {scene.scene_metadata.map_name}\n"
                 f"command {cmd}, speed {speed:.1f} m/s", fontsize=9)
    ax.legend(loc="lower right", fontsize=7)
