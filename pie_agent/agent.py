"""PIEAgent: the PIE planner behind NAVSIM's ``AbstractAgent`` (navsim-interface.md §2), trainable by the stock
``AgentLightningModule`` (``forward(features)``, scalar ``compute_loss``) and scorable by NAVSIM's scripts.

Inputs: current ``cam_l0``/``cam_f0``/``cam_r0`` + ``lidar_pc`` (:mod:`pie_agent.features`); targets:
:mod:`pie_agent.targets`. Optimiser: AdamW, lr 2e-4, weight decay 0.01 (paper Sec. IV-A; ``PIEConfig.lr`` /
``weight_decay``), optional per-epoch cosine or per-step warm-up + cosine schedule. See docs/pie_agent.md.
"""
from __future__ import annotations

import contextlib
import math
import warnings
from pathlib import Path
from typing import Any, Dict, List, Optional, Union

import numpy as np
import torch

from navsim_ext.compat import (
    AbstractAgent,
    AbstractFeatureBuilder,
    AbstractTargetBuilder,
    AgentInput,
    SensorConfig,
    Trajectory,
    TrajectorySampling,
    abstract_agent_init_kwargs,
)
from navsim_ext.training.checkpoint import load_agent_state_dict
from pie_agent.config import PIEConfig
from pie_agent.features import PIEFeatureBuilder
from pie_agent.loss import pie_loss
from pie_agent.targets import PIETargetBuilder

CURRENT_FRAME = [3]  # NAVSIM's 4 history frames: index 3 is the current one
SCHEDULERS = ("none", "cosine", "warmup_cosine")
CONFIG_CHECKPOINT_KEY = "pie_config"  # written into Lightning checkpoints by PIEConfigCheckpointCallback


def pie_sensor_config(motion_lidar_frames_back: int = 0, *more_frames_back: int) -> SensorConfig:
    """Only the three front cameras and the merged LiDAR of the current frame (as the v2 Transfuser); with
    ``motion_lidar_frames_back`` = n > 0 also the LiDAR n frames earlier (:mod:`pie_agent.lidar_motion`), and that of
    each of ``more_frames_back`` (> 0; the LiDAR velocity's refinement frame, :mod:`pie_agent.lidar_box_velocity`)."""
    back = sorted({n for n in (motion_lidar_frames_back, *more_frames_back) if n})
    lidar = [CURRENT_FRAME[0] - n for n in reversed(back)] + CURRENT_FRAME
    return SensorConfig(cam_f0=CURRENT_FRAME, cam_l0=CURRENT_FRAME, cam_l1=False, cam_l2=False,
                        cam_r0=CURRENT_FRAME, cam_r1=False, cam_r2=False, cam_b0=False, lidar_pc=lidar)


def resolve_config(config: Union[None, PIEConfig, Dict[str, Any], str]) -> PIEConfig:
    """A PIEConfig from an instance, a mapping (optional ``preset`` key; Hydra node) or a YAML path."""
    if config is None:
        return PIEConfig.paper()
    if isinstance(config, PIEConfig):
        return config
    if isinstance(config, str):
        return PIEConfig.from_yaml(config)
    if hasattr(config, "items"):
        return PIEConfig.from_dict(dict(config), source="PIEAgent config")
    raise TypeError(f"PIEAgent: config must be a PIEConfig, a mapping or a YAML path, got {type(config).__name__}")


def resolve_device(device: str) -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    resolved = torch.device(device)
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"PIEAgent: device {device!r} requested but CUDA is not available")
    return resolved


def state_dict_mismatch(expected: Dict[str, torch.Tensor], given: Dict[str, torch.Tensor], limit: int = 8) -> str:
    """Human-readable list of missing / unexpected / shape-mismatched keys ('' when they fit)."""
    missing = sorted(set(expected) - set(given))
    unexpected = sorted(set(given) - set(expected))
    shapes = sorted(f"{k}: checkpoint {tuple(given[k].shape)} vs agent {tuple(expected[k].shape)}"
                    for k in set(expected) & set(given) if tuple(given[k].shape) != tuple(expected[k].shape))
    lines = []
    for title, items in (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatches", shapes)):
        if items:
            more = f" ... (+{len(items) - limit} more)" if len(items) > limit else ""
            lines.append(f"{len(items)} {title}: {', '.join(items[:limit])}{more}")
    return "; ".join(lines)


def stored_config(path: str) -> Optional[Dict[str, Any]]:
    """The PIEConfig fields our training saved in a Lightning checkpoint (``None``: none stored, or unreadable)."""
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception:  # callers load the checkpoint themselves and report its errors
        return None
    stored = payload.get(CONFIG_CHECKPOINT_KEY) if isinstance(payload, dict) else None
    return dict(stored) if isinstance(stored, dict) else None


def _stored_config_diff(path: str, config: PIEConfig) -> str:
    """Fields where the PIEConfig saved in a Lightning checkpoint differs from ``config`` ('' if none stored)."""
    stored = stored_config(path)
    if stored is None:
        return ""
    current = config.to_dict()
    diff = [f"{k}={stored[k]!r} (agent: {current.get(k)!r})" for k in sorted(stored) if stored[k] != current.get(k)]
    return f"; the checkpoint was trained with {', '.join(diff)}" if diff else ""


def warmup_cosine_factor(warmup_steps: int, total_steps: int, min_ratio: float):
    """lr multiplier of step s: linear 0 -> 1 over ``warmup_steps``, then cosine 1 -> ``min_ratio`` at
    ``total_steps`` (held there after)."""
    def factor(step: int) -> float:
        if step < warmup_steps:
            return (step + 1) / warmup_steps
        progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
        return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return factor


class PIEAgent(AbstractAgent):
    """NAVSIM agent wrapping :class:`pie_agent.model.pie.PIEModel`; ``initialize()`` loads ``checkpoint_path``."""

    requires_scene = False

    def __init__(
        self,
        config: Union[None, PIEConfig, Dict[str, Any], str] = None,
        trajectory_sampling: Optional[TrajectorySampling] = None,
        checkpoint_path: Optional[str] = None,
        scheduler: str = "cosine",
        scheduler_epochs: int = 100,
        scheduler_steps: int = 0,
        warmup_steps: int = 0,
        min_lr_ratio: float = 0.05,
        device: str = "cpu",
        inference_seed: Optional[int] = 0,
        require_map: bool = True,
        visualization_every_n_steps: int = 0,
        visualization_dir: Optional[str] = None,
    ):
        if trajectory_sampling is None:
            trajectory_sampling = TrajectorySampling(time_horizon=4, interval_length=0.5)
        super().__init__(**abstract_agent_init_kwargs(trajectory_sampling))
        self._trajectory_sampling = trajectory_sampling  # NAVSIM v1's base class does not store it
        self.config = resolve_config(config)
        if trajectory_sampling.num_poses != self.config.num_poses:
            raise ValueError(f"PIEAgent: trajectory_sampling has {trajectory_sampling.num_poses} poses, "
                             f"PIEConfig.num_poses is {self.config.num_poses}")
        if scheduler not in SCHEDULERS:
            raise ValueError(f"PIEAgent: scheduler {scheduler!r} is not one of {SCHEDULERS}")
        self._checkpoint_path = checkpoint_path
        self._scheduler = scheduler
        self._scheduler_epochs = int(scheduler_epochs)
        if scheduler == "warmup_cosine" and int(scheduler_steps) <= int(warmup_steps):
            raise ValueError(f"PIEAgent: scheduler 'warmup_cosine' needs scheduler_steps > warmup_steps, got "
                             f"{scheduler_steps} and {warmup_steps}")
        self._scheduler_steps, self._warmup_steps = int(scheduler_steps), int(warmup_steps)
        self._min_lr_ratio = float(min_lr_ratio)
        self._device_name = device
        self._inference_seed = inference_seed
        self._require_map = require_map
        self._visualization_every_n_steps = int(visualization_every_n_steps)
        self._visualization_dir = visualization_dir
        self.last_loss_parts: Optional[Dict[str, torch.Tensor]] = None

        from pie_agent.model.pie import PIEModel  # deferred: importing the model pulls in every block

        self.model = PIEModel(self.config)

    # ------------------------------------------------------------------ NAVSIM contract
    def name(self) -> str:
        return self.__class__.__name__

    def get_sensor_config(self) -> SensorConfig:
        return pie_sensor_config(self.config.earlier_lidar_frames_back,
                                 self.config.dense_velocity_lidar_refine_frames_back)

    def initialize(self) -> None:
        """Load ``checkpoint_path`` (Lightning ``agent.``-prefixed, or a plain agent/model state dict) onto
        ``device``. Without a checkpoint the weights stay as they are (with a warning: they are untrained)."""
        device = resolve_device(self._device_name)
        if self._checkpoint_path is None:
            warnings.warn("PIEAgent.initialize(): checkpoint_path is None, keeping the current (untrained?) weights")
        else:
            self.load_checkpoint(self._checkpoint_path)
        self.to(device)
        self.eval()

    def load_checkpoint(self, path: Union[str, Path]) -> None:
        """Strictly load weights from ``path``; ValueError naming the file and the mismatched keys/shapes."""
        path = str(path)
        state = load_agent_state_dict(path, map_location="cpu")
        expected = self.state_dict()
        if not any(k.startswith("model.") for k in state) and any(f"model.{k}" in expected for k in state):
            state = {f"model.{k}": v for k, v in state.items()}  # a bare PIEModel state dict
        problem = state_dict_mismatch(expected, state)
        if problem:
            raise ValueError(f"checkpoint {path} does not fit PIEAgent with this PIEConfig: {problem}"
                             f"{_stored_config_diff(path, self.config)}")
        self.load_state_dict(state, strict=True)

    def get_feature_builders(self) -> List[AbstractFeatureBuilder]:
        return [PIEFeatureBuilder(self.config)]

    def get_target_builders(self) -> List[AbstractTargetBuilder]:
        return [PIETargetBuilder(self._trajectory_sampling, self.config, require_map=self._require_map)]

    def forward(self, features: Dict[str, torch.Tensor],
                targets: Optional[Dict[str, torch.Tensor]] = None) -> Dict[str, torch.Tensor]:
        return self.model(features, targets)

    def compute_loss(self, features: Dict[str, torch.Tensor], targets: Dict[str, torch.Tensor],
                     predictions: Dict[str, torch.Tensor]) -> torch.Tensor:
        """Scalar PIE loss (stock NAVSIM); the weighted parts go to ``last_loss_parts`` for logging."""
        parts = pie_loss(targets, predictions, self.config, features)
        self.last_loss_parts = {k: v.detach() for k, v in parts.items() if k != "loss"}
        return parts["loss"]

    def get_optimizers(self) -> Union[torch.optim.Optimizer, Dict[str, Any]]:
        parameters = [p for p in self.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(parameters, lr=self.config.lr, weight_decay=self.config.weight_decay)
        if self._scheduler == "none":
            return optimizer
        if self._scheduler == "warmup_cosine":  # per optimiser step: for short budgets counted in steps
            factor = warmup_cosine_factor(self._warmup_steps, self._scheduler_steps, self._min_lr_ratio)
            scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
            return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=max(1, self._scheduler_epochs))
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}

    def get_training_callbacks(self) -> List[Any]:
        from pie_agent.callbacks import PIEConfigCheckpointCallback, PIEVisualizationCallback

        callbacks: List[Any] = [PIEConfigCheckpointCallback()]
        if self._visualization_every_n_steps > 0:
            callbacks.append(PIEVisualizationCallback(self._visualization_every_n_steps, self._visualization_dir))
        return callbacks

    # ------------------------------------------------------------------ inference
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def _inference_rng(self):
        """Fixed diffusion noise per call when ``inference_seed`` is set, without touching the global RNG."""
        if self._inference_seed is None:
            return contextlib.nullcontext()
        devices = [self.device] if self.device.type == "cuda" else []

        @contextlib.contextmanager
        def seeded():
            with torch.random.fork_rng(devices=devices):
                torch.manual_seed(int(self._inference_seed))
                yield

        return seeded()

    def predict(self, agent_input: AgentInput) -> Dict[str, np.ndarray]:
        """Every prediction for one sample (batch axis dropped) as CPU numpy arrays, plus the features."""
        self.eval()
        features: Dict[str, torch.Tensor] = {}
        for builder in self.get_feature_builders():
            features.update(builder.compute_features(agent_input))
        batch = {k: v.unsqueeze(0).to(self.device) for k, v in features.items()}
        with torch.no_grad(), self._inference_rng():
            predictions = self.forward(batch)
        out = {f"feature/{k}": v.numpy() for k, v in features.items()}
        out.update({k: v[0].detach().float().cpu().numpy() for k, v in predictions.items() if v.dim() > 0})
        return out

    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        """CPU ``Trajectory`` in the current ego frame; FloatingPointError if the network output is not finite."""
        poses = self.predict(agent_input)["trajectory"].astype(np.float32)
        if not np.all(np.isfinite(poses)):
            raise FloatingPointError(f"PIEAgent: the predicted trajectory is not finite: {poses.tolist()}")
        return Trajectory(poses, self._trajectory_sampling)


__all__ = ["PIEAgent", "pie_sensor_config", "resolve_config", "state_dict_mismatch"]
