"""Scene pictures: bird's-eye view (map, agents, ego history/future, extra trajectories) and camera views.

``plot_scene(scene, path, trajectories={"PIE": poses})`` writes one PNG; poses are ``(N, 3)`` in the
current ego frame (NAVSIM ``Trajectory.poses``).
"""
from __future__ import annotations

from navsim_ext.visualization.bev import draw_bev
from navsim_ext.visualization.scene_plot import plot_cameras, plot_scene

__all__ = ["draw_bev", "plot_cameras", "plot_scene"]
