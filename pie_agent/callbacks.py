"""Lightning callbacks returned by ``PIEAgent.get_training_callbacks()``.

* :class:`PIEConfigCheckpointCallback` stores the agent's :class:`PIEConfig` in every checkpoint (key
  ``pie_config``), so a later ``initialize()`` with a different config can say which fields differ.
* :class:`PIEVisualizationCallback` writes a PNG every ``every_n_steps`` training steps (camera strip, LiDAR BEV
  with GT / predicted / candidate trajectories, BEV semantic target vs prediction) to
  ``<output_dir or trainer.default_root_dir/visualizations>/step_NNNNNNN.png``.
"""
from __future__ import annotations

import os
from typing import Any, Dict, Optional

import pytorch_lightning as pl
import torch

from pie_agent.agent import CONFIG_CHECKPOINT_KEY


def _agent(pl_module: pl.LightningModule):
    return getattr(pl_module, "agent", pl_module)


class PIEConfigCheckpointCallback(pl.Callback):
    """Adds ``checkpoint["pie_config"] = agent.config.to_dict()`` (ignored by every loader)."""

    def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule,
                           checkpoint: Dict[str, Any]) -> None:
        config = getattr(_agent(pl_module), "config", None)
        if config is not None and hasattr(config, "to_dict"):
            checkpoint[CONFIG_CHECKPOINT_KEY] = config.to_dict()


class PIEVisualizationCallback(pl.Callback):
    """Periodic training picture of the first sample of the batch (rank 0 only; eval-mode forward)."""

    def __init__(self, every_n_steps: int = 500, output_dir: Optional[str] = None):
        if every_n_steps < 1:
            raise ValueError(f"PIEVisualizationCallback: every_n_steps must be >= 1, got {every_n_steps}")
        self.every_n_steps = every_n_steps
        self.output_dir = output_dir
        self.written = []

    def _folder(self, trainer: pl.Trainer) -> str:
        return self.output_dir or os.path.join(str(trainer.default_root_dir), "visualizations")

    def on_train_batch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule, outputs: Any, batch: Any,
                           batch_idx: int) -> None:
        step = int(trainer.global_step)
        if not trainer.is_global_zero or (step - 1) % self.every_n_steps != 0:
            return
        from pie_agent.plotting import plot_training_sample

        features, targets = batch
        sample_features = {k: v[:1] for k, v in features.items()}
        agent = _agent(pl_module)
        was_training = agent.training
        agent.eval()
        try:
            with torch.no_grad():
                predictions = agent.forward(sample_features)
        finally:
            agent.train(was_training)

        def first(values: Dict[str, torch.Tensor]) -> Dict[str, Any]:
            return {k: v[0].detach().float().cpu().numpy() for k, v in values.items()
                    if isinstance(v, torch.Tensor) and v.dim() > 0}

        path = os.path.join(self._folder(trainer), f"step_{step:07d}.png")
        plot_training_sample(first(sample_features), first({k: v[:1] for k, v in targets.items()}),
                             first(predictions), path, title=f"step {step}",
                             radius=float(getattr(getattr(agent, "config", None), "bev_radius", 32.0)))
        self.written.append(path)


__all__ = ["PIEConfigCheckpointCallback", "PIEVisualizationCallback", "CONFIG_CHECKPOINT_KEY"]
