"""trajectory_fit: the split of the chosen trajectory's L1 into oracle / nearest-anchor / hit rate is consistent."""
import pytest
import torch

from pie_agent.config import PIEConfig
from pie_agent.diagnostics import trajectory_fit
from pie_agent.model.pie import PIEModel


def _batches(config: PIEConfig, n: int, batch: int = 3):
    generator = torch.Generator().manual_seed(1)
    for _ in range(n):
        features = {"camera_feature": torch.rand(batch, 3, config.camera_height, config.camera_width, generator=generator),
                    "lidar_feature": torch.rand(batch, 1, config.lidar_resolution, config.lidar_resolution,
                                                generator=generator),
                    "status_feature": torch.cat([torch.eye(4)[torch.tensor([0, 1, 2][:batch])],
                                                 torch.rand(batch, 4, generator=generator) * 5], dim=1)}
        steps = torch.arange(1, config.num_poses + 1, dtype=torch.float32)
        trajectory = torch.stack([steps[None].expand(batch, -1) * 2.0, torch.zeros(batch, config.num_poses),
                                  torch.zeros(batch, config.num_poses)], dim=-1)
        yield features, {"trajectory": trajectory}


@pytest.mark.parametrize("diffusion", [True, False])
def test_trajectory_fit_is_consistent_and_reproducible(diffusion):
    config = PIEConfig.tiny(diffusion_head=diffusion)
    torch.manual_seed(0)
    model = PIEModel(config).train()
    first = trajectory_fit(model, _batches(config, 2))
    assert model.training  # restored
    assert first == trajectory_fit(model, _batches(config, 2))  # seeded diffusion noise
    assert first["samples"] == 6 and first["l1_chosen"] > 0 and first["final_point_error_m"] > 0
    if diffusion:
        assert first["l1_oracle"] <= first["l1_chosen"] + 1e-6
        assert first["l1_oracle"] <= first["l1_at_nearest_anchor"] + 1e-6
        assert 0.0 <= first["mode_hit_rate"] <= 1.0
    else:
        assert "l1_oracle" not in first and "mode_hit_rate" not in first
    assert trajectory_fit(model, _batches(config, 5), max_samples=4)["samples"] == 6  # stops after the batch reaching 4


def test_trajectory_fit_refuses_empty_input():
    with pytest.raises(ValueError, match="no batches"):
        trajectory_fit(PIEModel(PIEConfig.tiny()), [])
