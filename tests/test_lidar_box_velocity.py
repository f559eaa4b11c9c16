"""pie_agent.lidar_box_velocity: a box's velocity measured from two LiDAR sweeps, and its hook in PIEModel."""
import numpy as np
import pytest
import torch

from pie_agent.config import PIEConfig
from pie_agent.features import lidar_bev_histogram
from pie_agent.lidar_box_velocity import blur, box_sample_grid, lidar_box_velocities

RADIUS, CELLS = 32.0, 128  # 0.5 m cells, as the small preset's 256 over 64 m


def _faces(x, y, heading, length=4.6, width=1.9, step=0.05):
    """(3, N) returns on the rear face and the left side of a box: the L a sensor behind-right of it sees."""
    forward, left = np.array([np.cos(heading), np.sin(heading)]), np.array([-np.sin(heading), np.cos(heading)])
    rear = [np.array([x, y]) - forward * length / 2 + left * t for t in np.arange(-width / 2, width / 2, step)]
    side = [np.array([x, y]) + left * width / 2 + forward * t for t in np.arange(-length / 2, length / 2, step)]
    points = np.array(rear + side)
    return np.vstack([points.T, np.ones(len(points))])


def _histogram(*clouds):
    return torch.from_numpy(lidar_bev_histogram(np.hstack(clouds), CELLS, RADIUS))[None]


def _box(x, y, heading):
    return torch.tensor([[[x, y, heading, 4.6, 1.9]]])


def test_recovers_a_moving_and_a_stopped_vehicle_from_a_wrong_network_velocity():
    heading, speed, interval = 0.3, 8.0, 1.0
    forward = np.array([np.cos(heading), np.sin(heading)])
    then, now = np.array([6.0, 3.0]), np.array([6.0, 3.0]) + forward * speed * interval
    parked = np.array([-10.0, -8.0])
    current = _histogram(_faces(*now, heading), _faces(*parked, 1.2))
    earlier = _histogram(_faces(*then, heading), _faces(*parked, 1.2))
    states = torch.cat([_box(*now, heading), _box(*parked, 1.2)], dim=1)
    network = torch.tensor([[[*(forward * 5.0)], [2.0 * np.cos(1.2), 2.0 * np.sin(1.2)]]])  # 3 and 2 m/s off
    measured = lidar_box_velocities(current, earlier, states, network.float(), RADIUS, interval)[0].numpy()
    assert np.linalg.norm(measured[0] - forward * speed) < 0.3
    assert np.linalg.norm(measured[1]) < 0.3
    # the same shift over half the time is twice the speed
    half = lidar_box_velocities(current, earlier, states[:, :1], network[:, :1].float() * 2, RADIUS, interval / 2)
    assert np.linalg.norm(half[0, 0].numpy() - forward * 2 * speed) < 0.6


def test_keeps_the_network_velocity_where_the_lidar_cannot_tell():
    heading = 0.0
    current = _histogram(_faces(5.0, 0.0, heading))
    earlier = _histogram(_faces(-20.0, 15.0, heading))  # nothing near this box's path in the window
    empty = _box(-15.0, -15.0, heading)  # no current returns inside at all
    states = torch.cat([_box(5.0, 0.0, heading), empty], dim=1)
    network = torch.tensor([[[3.0, 0.0], [1.5, -0.5]]])
    measured = lidar_box_velocities(current, earlier, states, network, RADIUS, 1.0)
    assert torch.equal(measured, network)


def test_the_search_is_centred_on_the_network_and_limited_to_its_window():
    # a true 8 m/s: a network saying 1 m/s and a 3 m window cannot reach it, a 10 m one can
    heading, forward = 0.0, np.array([1.0, 0.0])
    now = np.array([4.0, 2.0])
    current, earlier = _histogram(_faces(*now, heading)), _histogram(_faces(*(now - forward * 8.0), heading))
    network = torch.tensor([[[1.0, 0.0]]])
    narrow = lidar_box_velocities(current, earlier, _box(*now, heading), network, RADIUS, 1.0, search_m=3.0)
    wide = lidar_box_velocities(current, earlier, _box(*now, heading), network, RADIUS, 1.0, search_m=10.0)
    assert narrow[0, 0, 0] <= 4.0 + 1e-4
    assert abs(float(wide[0, 0, 0]) - 8.0) < 0.3


def test_sample_grid_covers_the_box_and_blur_keeps_mass():
    x, y, forward, area = box_sample_grid(torch.tensor([[[1.0, 2.0, np.pi / 2, 4.0, 2.0]]]), margin_m=0.5)
    assert torch.allclose(forward, torch.tensor([[[0.0, 1.0]]]), atol=1e-6)
    # heading +90 deg: the box's 5 m (with margins) run along y, its 3 m along x
    assert float(y.max() - y.min()) == pytest.approx(5.0 * (1 - 1 / 32), abs=1e-4)
    assert float(x.max() - x.min()) == pytest.approx(3.0 * (1 - 1 / 16), abs=1e-4)
    assert float(area) == pytest.approx(15.0 / 512)
    spot = torch.zeros(1, 1, 32, 32)
    spot[0, 0, 16, 16] = 1.0
    smooth = blur(spot, 1.0)
    assert float(smooth.sum()) == pytest.approx(1.0, abs=1e-5) and float(smooth.max()) < 0.2


def test_bad_inputs_are_named():
    current = torch.zeros(1, 1, 8, 8)
    with pytest.raises(ValueError, match="must both be"):
        lidar_box_velocities(current, torch.zeros(1, 1, 8, 9), torch.zeros(1, 2, 5), torch.zeros(1, 2, 2), 4.0, 1.0)
    with pytest.raises(ValueError, match="states"):
        lidar_box_velocities(current, current, torch.zeros(1, 2, 4), torch.zeros(1, 2, 2), 4.0, 1.0)
    with pytest.raises(ValueError, match="interval_s"):
        lidar_box_velocities(current, current, torch.zeros(1, 2, 5), torch.zeros(1, 2, 2), 4.0, 0.0)
    with pytest.raises(ValueError, match="dense_velocity_lidar_search_m"):
        PIEConfig.tiny(dense_agent_head=True, dense_velocity_lidar_search_m=5.0)  # no earlier frame
    with pytest.raises(ValueError, match="dense_velocity_lidar_search_m"):
        PIEConfig.tiny(dense_agent_head=True, earlier_lidar_input=2, dense_velocity_lidar_search_m=-1.0)


def test_model_measures_at_inference_and_trains_on_the_network_velocity():
    from pie_agent.features import PREVIOUS_LIDAR_KEY
    from pie_agent.model.pie import PIEModel

    torch.manual_seed(0)
    config = PIEConfig.tiny(dense_agent_head=True, earlier_lidar_input=2, dense_velocity_lidar_search_m=5.0)
    model = PIEModel(config)
    r = config.lidar_resolution
    lidar = (torch.rand(2, 1, r, r) > 0.9).float()
    features = {"camera_feature": torch.rand(2, 3, config.camera_height, config.camera_width),
                "lidar_feature": lidar, "status_feature": torch.rand(2, 8), PREVIOUS_LIDAR_KEY: lidar.roll(2, dims=2)}
    model.eval()
    with torch.no_grad():
        pred = model(features)
    expected = lidar_box_velocities(lidar, features[PREVIOUS_LIDAR_KEY], pred["dense_agent_states"],
                                    pred["dense_agent_velocities_network"], config.bev_radius, 1.0, search_m=5.0)
    assert torch.allclose(pred["dense_agent_velocities"], expected)
    assert not torch.allclose(pred["dense_agent_velocities"], pred["dense_agent_velocities_network"])
    model.train()
    assert "dense_agent_velocities_network" not in model(features)  # the loss reads the regression, unchanged


def test_the_refinement_frame_reaches_the_sensor_config_features_and_model():
    from pie_agent.agent import PIEAgent, pie_sensor_config
    from pie_agent.features import PREVIOUS_LIDAR_KEY, VELOCITY_LIDAR_KEY, PIEFeatureBuilder
    from pie_agent.lidar_box_velocity import REFINE_SEARCH_M
    from pie_agent.model.pie import PIEModel

    assert pie_sensor_config(2, 1).lidar_pc == [1, 2, 3] and pie_sensor_config(2, 0).lidar_pc == [1, 3]
    config = PIEConfig.tiny(dense_agent_head=True, earlier_lidar_input=2, dense_velocity_lidar_search_m=5.0,
                            dense_velocity_lidar_refine_frames_back=1)
    assert PIEAgent(config=config).get_sensor_config().lidar_pc == [1, 2, 3]
    assert PIEFeatureBuilder(config).get_unique_name().endswith("_vel1")
    torch.manual_seed(0)
    model = PIEModel(config).eval()
    r = config.lidar_resolution
    lidar = (torch.rand(1, 1, r, r) > 0.9).float()
    features = {"camera_feature": torch.rand(1, 3, config.camera_height, config.camera_width),
                "lidar_feature": lidar, "status_feature": torch.rand(1, 8), PREVIOUS_LIDAR_KEY: lidar.roll(2, dims=2)}
    with pytest.raises(KeyError, match=VELOCITY_LIDAR_KEY):
        model(features)
    features[VELOCITY_LIDAR_KEY] = lidar.roll(1, dims=2)
    with torch.no_grad():
        pred = model(features)
    first = lidar_box_velocities(lidar, features[PREVIOUS_LIDAR_KEY], pred["dense_agent_states"],
                                 pred["dense_agent_velocities_network"], config.bev_radius, 1.0, search_m=5.0)
    refined = lidar_box_velocities(lidar, features[VELOCITY_LIDAR_KEY], pred["dense_agent_states"], first,
                                   config.bev_radius, 0.5, search_m=REFINE_SEARCH_M)
    assert torch.allclose(pred["dense_agent_velocities"], refined)
    for bad in (dict(dense_velocity_lidar_refine_frames_back=1),  # no first measurement to refine
                dict(dense_velocity_lidar_search_m=5.0, dense_velocity_lidar_refine_frames_back=2),  # not nearer
                dict(dense_velocity_lidar_search_m=5.0, dense_velocity_lidar_refine_frames_back=-1)):
        with pytest.raises(ValueError, match="dense_velocity_lidar_refine_frames_back"):
            PIEConfig.tiny(dense_agent_head=True, earlier_lidar_input=2, **bad)


def test_a_braking_vehicle_reads_nearer_its_speed_on_the_nearer_frame():
    """Braking at 4 m/s^2 down to 4 m/s now (8 m/s 1 s ago): the 1 s mean reads 6 m/s, the last 0.5 s 5."""
    from pie_agent.lidar_box_velocity import REFINE_SEARCH_M

    now, speed, decel = np.array([5.0, 0.0]), 4.0, 4.0
    back = lambda t: now - np.array([speed * t + 0.5 * decel * t * t, 0.0])  # noqa: E731 position t s ago
    current = _histogram(_faces(*now, 0.0))
    one = lidar_box_velocities(current, _histogram(_faces(*back(1.0), 0.0)), _box(*now, 0.0),
                               torch.tensor([[[4.0, 0.0]]]), RADIUS, 1.0)
    half = lidar_box_velocities(current, _histogram(_faces(*back(0.5), 0.0)), _box(*now, 0.0), one, RADIUS, 0.5,
                                search_m=REFINE_SEARCH_M)
    assert abs(float(one[0, 0, 0]) - 6.0) < 0.3 and abs(float(half[0, 0, 0]) - 5.0) < 0.3
