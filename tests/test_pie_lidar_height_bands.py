"""PIEConfig.lidar_height_bands: the LiDAR branch also reads the current sweep split into height bands (not in the
paper). The histograms, config checks, the encoder's width and the forward pass, the builder on loader scenes, and
the bench pipeline's feature key."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from _pie_agent_helpers import TINY, synthetic_world, use_world_maps, world_loader
from pie_agent.config import PIEConfig
from pie_agent.features import LIDAR_BANDS_KEY, lidar_band_histograms, lidar_bev_histogram
from pie_agent.model.pie import PIEModel


def test_band_histograms_split_the_sweep_by_height_and_one_band_is_pie_s_histogram():
    rng = np.random.default_rng(0)
    points = np.stack([rng.uniform(-10, 10, 4000), rng.uniform(-10, 10, 4000), rng.uniform(-1, 6, 4000)])
    split = lidar_band_histograms(points, 32, 10.0, (0.2, 2.5, 100.0))
    assert split.shape == (2, 32, 32) and split.dtype == np.float32
    low_only = points[:, (points[2] >= 0.2) & (points[2] < 2.5)]
    assert np.array_equal(split[0], lidar_band_histograms(low_only, 32, 10.0, (-5.0, 100.0))[0])
    # one band over PIE's range is PIE's histogram (which keeps z > 0.2: no point lies exactly there)
    assert np.array_equal(lidar_band_histograms(points, 32, 10.0, (0.2, 100.0)), lidar_bev_histogram(points, 32, 10.0))


def test_config_checks_the_edges():
    assert PIEConfig.tiny().lidar_band_channels == 0
    config = PIEConfig.tiny(lidar_height_bands=[0.2, 2.5, 100])
    assert config.lidar_height_bands == (0.2, 2.5, 100.0) and config.lidar_band_channels == 2
    for bad in ([1.0], [2.5, 0.2], [0.2, 0.2], ["low", 3.0], [0.2, float("inf")], 3.0):
        with pytest.raises(ValueError, match="lidar_height_bands"):
            PIEConfig.tiny(lidar_height_bands=bad)


def _features(config: PIEConfig, batch: int = 2):
    g = torch.Generator().manual_seed(0)
    r = config.lidar_resolution
    return {"camera_feature": torch.rand(batch, 3, config.camera_height, config.camera_width, generator=g),
            "lidar_feature": (torch.rand(batch, 1, r, r, generator=g) > 0.9).float(),
            "status_feature": torch.cat([torch.eye(4)[[1] * batch], torch.rand(batch, 4, generator=g)], dim=1),
            LIDAR_BANDS_KEY: (torch.rand(batch, config.lidar_band_channels, r, r, generator=g) > 0.9).float()}


def test_the_lidar_encoder_reads_the_bands_and_the_output_depends_on_them():
    torch.manual_seed(0)
    model = PIEModel(PIEConfig.tiny(lidar_height_bands=(0.2, 2.5, 100.0), earlier_lidar_input=1)).eval()
    assert model.backbone.lidar_encoder.conv1.in_channels == 4  # histogram, earlier frame, two bands
    model = PIEModel(PIEConfig.tiny(lidar_height_bands=(0.2, 2.5, 100.0))).eval()
    features = _features(model.config)
    with torch.no_grad():
        torch.manual_seed(1)
        first = model(features)["trajectory"]
        torch.manual_seed(1)
        other = model({**features, LIDAR_BANDS_KEY: torch.zeros_like(features[LIDAR_BANDS_KEY])})["trajectory"]
    assert not torch.allclose(first, other)
    with pytest.raises(ValueError, match=LIDAR_BANDS_KEY):
        model({k: v for k, v in features.items() if k != LIDAR_BANDS_KEY})
    with pytest.raises(ValueError, match="rebuild"):
        model({**features, LIDAR_BANDS_KEY: features[LIDAR_BANDS_KEY][:, :1]})


def test_the_builder_writes_the_bands_on_loader_scenes_under_its_own_cache_name(monkeypatch):
    from pie_agent.agent import PIEAgent

    world = synthetic_world()
    use_world_maps(monkeypatch, world)
    plain = PIEAgent(config=TINY).get_feature_builders()[0]
    agent = PIEAgent(config={**TINY, "lidar_height_bands": [0.2, 2.5, 100.0]})
    builder = agent.get_feature_builders()[0]
    assert builder.get_unique_name() == plain.get_unique_name() + "_bands0.2-2.5-100"
    loader = world_loader(world, agent.get_sensor_config())
    agent_input = loader.get_agent_input_from_token(loader.tokens[0])
    features = builder.compute_features(agent_input)
    cloud = agent_input.lidars[-1].lidar_pc
    assert np.array_equal(features[LIDAR_BANDS_KEY].numpy(), lidar_band_histograms(cloud, 64, 32.0, (0.2, 2.5, 100.0)))
    assert features[LIDAR_BANDS_KEY].sum() > 0  # the synthetic sweep has returns in the bands
    with pytest.warns(UserWarning, match="untrained"):
        agent.initialize()
    assert np.isfinite(agent.compute_trajectory(agent_input).poses).all()


def test_the_bench_rebuilds_features_when_the_bands_or_the_road_target_change():
    from pie_agent.pipeline import FEATURE_FIELDS, PipelineConfig, feature_inputs

    assert {"lidar_height_bands", "bev_road_target"} <= set(FEATURE_FIELDS)
    cfg = PipelineConfig(out="unused", pie_config=("lidar_height_bands=[0.2,2.5,100]", "trajectory_cls_weight=30",
                                                   "bev_road_target=drivable_area_exact"))
    assert feature_inputs(cfg) == ["lidar_height_bands=[0.2,2.5,100]", "bev_road_target=drivable_area_exact"]
