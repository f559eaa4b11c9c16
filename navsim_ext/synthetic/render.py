"""Camera images from scene geometry with OpenCV: sky and off-road ground, map ground layers (painter's
order), then 3D boxes far-to-near with Lambert-like face shading; traffic-light heads show their lamp."""
from __future__ import annotations

from typing import Dict, List, Sequence, Tuple

import cv2
import numpy as np

from navsim_ext.maps.vector_map import GREEN, RED, YELLOW
from navsim_ext.synthetic.cameras import NEAR_PLANE_M, PinholeCamera, clip_polygon_near
from navsim_ext.synthetic.scenery import GROUND_COLORS, Scenery

RENDER_RADIUS_M = 75.0
SHIFT = 4  # fixed-point bits for sub-pixel polygon filling
SKY_TOP, SKY_HORIZON, OFFROAD = (200, 160, 110), (235, 215, 190), (92, 118, 104)
# box corner order: bottom face (fl, rl, rr, fr) then top face in the same order
FACES = ((4, 5, 6, 7), (0, 3, 2, 1), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7))
FACE_NORMALS = np.array([[0, 0, 1], [0, 0, -1], [0, 1, 0], [-1, 0, 0], [0, -1, 0], [1, 0, 0]], dtype=np.float64)
LIGHT_DIR = np.array([0.4, 0.3, 0.87])
LAMP_COLORS = {RED: (40, 40, 255), YELLOW: (30, 200, 255), GREEN: (90, 230, 60)}
_BACKGROUND: Dict[Tuple[int, int, float], np.ndarray] = {}


def box_corners_3d(boxes: np.ndarray) -> np.ndarray:
    """``(n, 7)`` boxes [x, y, z, l, w, h, yaw] -> ``(n, 8, 3)`` corners (bottom fl, rl, rr, fr, then top)."""
    sx = np.array([0.5, -0.5, -0.5, 0.5] * 2)
    sy = np.array([0.5, 0.5, -0.5, -0.5] * 2)
    sz = np.array([-0.5] * 4 + [0.5] * 4)
    lx = sx[None] * boxes[:, 3:4]
    ly = sy[None] * boxes[:, 4:5]
    lz = sz[None] * boxes[:, 5:6]
    c, s = np.cos(boxes[:, 6:7]), np.sin(boxes[:, 6:7])
    x = boxes[:, 0:1] + c * lx - s * ly
    y = boxes[:, 1:2] + s * lx + c * ly
    z = boxes[:, 2:3] + lz
    return np.stack([x, y, z], axis=-1)


def background(cam: PinholeCamera) -> np.ndarray:
    key = (cam.width, cam.height, float(cam.intrinsics[1, 2]))
    if key not in _BACKGROUND:
        img = np.empty((cam.height, cam.width, 3), dtype=np.uint8)
        horizon = int(round(cam.intrinsics[1, 2]))
        rows = np.clip(np.arange(cam.height) / max(horizon, 1), 0.0, 1.0)[:, None]
        sky = (1 - rows) * np.array(SKY_TOP) + rows * np.array(SKY_HORIZON)
        img[:] = sky[:, None, :].astype(np.uint8)
        img[max(horizon, 0):] = OFFROAD
        _BACKGROUND[key] = img
    return _BACKGROUND[key].copy()


def _to_pixels(uv: np.ndarray) -> np.ndarray:
    return np.round(np.clip(uv, -30000, 30000) * (1 << SHIFT)).astype(np.int32)


def ground_in_ego_frame(scenery: Scenery, ego_pose: Sequence[float]) -> List[Tuple[str, np.ndarray]]:
    """Ground polygons near the ego, per layer: (name, (P, K, 3) ego-frame vertices)."""
    ex, ey, eh = ego_pose
    c, s = np.cos(eh), np.sin(eh)
    out = []
    for layer in scenery.layers:
        if len(layer.centers) == 0:
            continue
        keep = np.hypot(layer.centers[:, 0] - ex, layer.centers[:, 1] - ey) - layer.radii < RENDER_RADIUS_M
        if not keep.any():
            continue
        g = layer.polygons[keep] - (ex, ey)
        local = np.stack([c * g[..., 0] + s * g[..., 1], -s * g[..., 0] + c * g[..., 1], np.zeros(g.shape[:2])], axis=-1)
        out.append((layer.name, local))
    return out


def draw_ground(img: np.ndarray, cam: PinholeCamera, ground: List[Tuple[str, np.ndarray]]) -> None:
    for name, local in ground:
        pc = cam.ego_to_camera(local)
        z = pc[..., 2]
        zmin, zmax = z.min(axis=1), z.max(axis=1)
        uv = cam.project(pc)
        front = zmin >= NEAR_PLANE_M
        visible = front & (uv[..., 0].max(axis=1) >= 0) & (uv[..., 0].min(axis=1) <= cam.width) & (uv[..., 1].max(axis=1) >= 0)
        if visible.any():
            cv2.fillPoly(img, _to_pixels(uv[visible]), GROUND_COLORS[name], lineType=cv2.LINE_AA, shift=SHIFT)
        polys = []
        for k in np.where(~front & (zmax > NEAR_PLANE_M))[0]:
            clipped = clip_polygon_near(pc[k])
            if len(clipped) >= 3:
                polys.append(_to_pixels(cam.project(clipped)))
        if polys:
            cv2.fillPoly(img, polys, GROUND_COLORS[name], lineType=cv2.LINE_AA, shift=SHIFT)


def draw_boxes(img: np.ndarray, cam: PinholeCamera, boxes: np.ndarray, colors: Sequence[Tuple[int, int, int]],
               kinds: Sequence[str], lamp_states: Sequence[int]) -> None:
    """Boxes ``(n, 7)`` in the ego frame, painted far to near; ``kinds`` picks details (windows, lamps)."""
    if len(boxes) == 0:
        return
    corners = box_corners_3d(boxes)
    cam_corners = cam.ego_to_camera(corners)
    order = np.argsort(-np.linalg.norm(boxes[:, :2] - cam.translation[:2], axis=1), kind="stable")
    for i in order:
        pc = cam_corners[i]
        if pc[:, 2].max() < NEAR_PLANE_M or np.linalg.norm(boxes[i, :2]) > RENDER_RADIUS_M:
            continue
        uv_all = cam.project(pc)
        if (pc[:, 2] > NEAR_PLANE_M).all() and (uv_all[:, 0].max() < 0 or uv_all[:, 0].min() > cam.width
                                                 or uv_all[:, 1].max() < 0 or uv_all[:, 1].min() > cam.height):
            continue
        yaw = boxes[i, 6]
        rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        normals = FACE_NORMALS @ rot.T
        base = np.array(colors[i], dtype=np.float64)
        for f, face in enumerate(FACES):
            center = corners[i, list(face)].mean(axis=0)
            if np.dot(normals[f], center - cam.translation) >= 0:
                continue  # back face
            shade = 1.0 if f == 0 else 0.55 + 0.4 * abs(float(np.dot(normals[f], LIGHT_DIR)))
            _fill_face(img, cam, pc[list(face)], tuple(int(v) for v in np.clip(base * shade, 0, 255)))
            if kinds[i] == "vehicle" and f >= 2:
                # a dark window band on the upper side faces makes cars read as cars
                q = pc[list(face)]
                b0, b1, t1, t0 = q[0], q[1], q[2], q[3]

                def at(u, v):
                    return (1 - v) * ((1 - u) * b0 + u * b1) + v * ((1 - u) * t0 + u * t1)
                band = np.array([at(0.08, 0.62), at(0.92, 0.62), at(0.92, 0.9), at(0.08, 0.9)])
                _fill_face(img, cam, band, (60, 45, 35))
            elif kinds[i] == "pedestrian" and f >= 2:
                q = pc[list(face)]
                head = np.array([q[0] + 0.86 * (q[3] - q[0]), q[1] + 0.86 * (q[2] - q[1]), q[2], q[3]])
                _fill_face(img, cam, head, (120, 160, 215))
        if kinds[i] == "light_head":
            _draw_lamps(img, cam, boxes[i], lamp_states[i])


def _fill_face(img, cam: PinholeCamera, quad_cam: np.ndarray, color) -> None:
    if quad_cam[:, 2].min() < NEAR_PLANE_M:
        quad_cam = clip_polygon_near(quad_cam)
        if len(quad_cam) < 3:
            return
    pts = _to_pixels(cam.project(quad_cam))
    cv2.fillConvexPoly(img, pts, color, lineType=cv2.LINE_AA, shift=SHIFT)


def _draw_lamps(img, cam: PinholeCamera, head: np.ndarray, state: int) -> None:
    x, y, z, length, _, _, yaw = head
    face = np.array([x - np.cos(yaw) * (length / 2 + 0.01), y - np.sin(yaw) * (length / 2 + 0.01)])
    # lamps face the traffic the head controls (-heading); from behind or the side they are invisible
    to_cam = cam.translation[:2] - face
    if np.dot(to_cam, [-np.cos(yaw), -np.sin(yaw)]) <= 0.1 * np.linalg.norm(to_cam):
        return
    for dz, lamp in ((0.32, RED), (0.0, YELLOW), (-0.32, GREEN)):
        p = cam.ego_to_camera(np.array([[face[0], face[1], z + dz]]))[0]
        if p[2] < 1.0:
            continue
        uv = cam.project(p)
        r = max(cam.intrinsics[0, 0] * 0.13 / p[2], 0.7)
        color = LAMP_COLORS[lamp] if lamp == state else (45, 45, 45)
        cv2.circle(img, (int(round(uv[0] * 16)), int(round(uv[1] * 16))), int(round(r * 16)), color, -1,
                   lineType=cv2.LINE_AA, shift=SHIFT)


def render_cameras(rig: Sequence[PinholeCamera], scenery: Scenery, ego_pose: Sequence[float], boxes: np.ndarray,
                   colors: List[Tuple[int, int, int]], kinds: List[str], lamp_states: List[int]) -> Dict[str, np.ndarray]:
    """BGR uint8 images ``(H, W, 3)`` per camera name; ``boxes`` ``(n, 7)`` in the ego frame (annotations and scenery)."""
    ground = ground_in_ego_frame(scenery, ego_pose)
    images = {}
    for cam in rig:
        img = background(cam)
        draw_ground(img, cam, ground)
        draw_boxes(img, cam, boxes, colors, kinds, lamp_states)
        images[cam.name] = img
    return images
