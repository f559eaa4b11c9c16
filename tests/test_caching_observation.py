"""10 Hz observation of a metric cache: NAVSIM's track interpolation rules, on hand-built frames."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from navsim_ext.pdm.observation_builder import forecast_tracks, interpolate_tracks, track_observations


def _frame(ego_pose, tracks):
    """tracks: list of (token, name, x, y, heading, vx, vy) in the ego frame."""
    boxes = np.array([[x, y, 0.0, 4.0, 2.0, 1.5, h] for _, _, x, y, h, _, _ in tracks]).reshape(-1, 7)
    velocity = np.array([[vx, vy, 0.0] for *_, vx, vy in tracks]).reshape(-1, 3)
    annotations = SimpleNamespace(boxes=boxes, velocity_3d=velocity, names=[t[1] for t in tracks],
                                  track_tokens=[t[0] for t in tracks])
    return SimpleNamespace(annotations=annotations, ego_status=SimpleNamespace(ego_pose=np.asarray(ego_pose)),
                           timestamp=0, token="f")


def test_interpolation_span_hold_and_global_frame():
    ego = [(100.0, 50.0, np.pi / 2), (100.0, 55.0, np.pi / 2), (100.0, 60.0, np.pi / 2)]
    frames = [
        _frame(ego[0], [("car", "vehicle", 10.0, 0.0, 0.0, 2.0, 0.0), ("cone", "traffic_cone", 5.0, 3.0, 0.0, 0.0, 0.0)]),
        _frame(ego[1], [("car", "vehicle", 6.0, 0.0, 0.0, 2.0, 0.0), ("ped", "pedestrian", 2.0, 2.0, 0.0, 1.0, 0.0)]),
        _frame(ego[2], [("car", "vehicle", 2.0, 0.0, 0.0, 2.0, 0.0)]),
    ]
    obs = interpolate_tracks(track_observations(frames), num_frames=11)
    car, cone, ped = (obs["object_tokens"].index(t) for t in ("car", "cone", "ped"))
    # the car, 10 m ahead of an ego heading north at (100, 50), is at (100, 60) globally; it is static
    centers = obs["object_corners"][:, car].mean(axis=1)
    np.testing.assert_allclose(centers[0], [100.0, 60.0], atol=1e-9)
    np.testing.assert_allclose(centers[5], [100.0, 61.0], atol=1e-9)  # t = 0.5 s: 6 m ahead of (100, 55)
    np.testing.assert_allclose(centers[3], [100.0, 60.6], atol=1e-9)  # linear in between
    assert obs["object_present"][:, car].all()
    # seen once (the cone at t0): held in every frame; the pedestrian only inside its span [0.5, 0.5] -> held too
    assert obs["object_present"][:, cone].all() and obs["object_present"][:, ped].all()
    assert obs["object_types"].tolist()[car] == 0 and obs["object_is_agent"][cone] == False  # noqa: E712
    # global velocity of the car: 2 m/s along the ego x axis, i.e. north
    assert abs(obs["object_first_speed"][car] - 2.0) < 1e-9


def test_track_appearing_later_is_absent_before():
    ego = (0.0, 0.0, 0.0)
    frames = [_frame(ego, [("a", "vehicle", 5.0, 0.0, 0.0, 0.0, 0.0)]),
              _frame(ego, [("a", "vehicle", 5.0, 0.0, 0.0, 0.0, 0.0), ("b", "vehicle", 9.0, 0.0, 0.0, 0.0, 0.0)]),
              _frame(ego, [("a", "vehicle", 5.0, 0.0, 0.0, 0.0, 0.0), ("b", "vehicle", 9.0, 0.0, 3.0, 0.0, 0.0)])]
    obs = interpolate_tracks(track_observations(frames), num_frames=11)
    b = obs["object_tokens"].index("b")
    assert not obs["object_present"][:5, b].any() and obs["object_present"][5:, b].all()
    assert np.isnan(obs["object_corners"][0, b]).all()
    forecast = forecast_tracks(track_observations(frames), num_frames=3)
    assert forecast["object_tokens"] == ["a"]  # PDM-Closed only sees what exists at t0
