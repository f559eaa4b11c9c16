"""Lightning wrapper for any trainable agent (mirrors ``navsim.planning.training.agent_lightning_module``).

Stock NAVSIM behaviour: ``prediction = agent.forward(features)``; ``loss = agent.compute_loss(features,
targets, prediction)``; log ``<prefix>/loss`` (on step and epoch, progress bar, ``sync_dist``);
``configure_optimizers`` returns ``agent.get_optimizers()`` unchanged (an optimizer, or a dict with
``optimizer`` and ``lr_scheduler``). The state-dict keys are ``agent.<...>`` as in NAVSIM checkpoints.

Added, and harmless for agents written for stock NAVSIM (``log_loss_parts=True`` by default):

* ``compute_loss`` may return a dict with a ``"loss"`` entry (DiffusionDrive's convention); ``"loss"`` is
  optimised and every other entry is logged as ``<prefix>/<name>``;
* an agent that must return a scalar (to stay trainable by stock NAVSIM) can put its named parts in the
  attribute ``agent.last_loss_parts`` (a dict) inside ``compute_loss``; they are logged the same way and
  the attribute is reset to ``None`` so a part is never logged twice.
"""

from __future__ import annotations

import numbers
from typing import Any, Dict, Mapping, Tuple

import pytorch_lightning as pl
import torch
from torch import Tensor

LOSS_PARTS_ATTRIBUTE = "last_loss_parts"

Batch = Tuple[Dict[str, Tensor], Dict[str, Tensor]]


def _batch_size(batch: Batch) -> int:
    """Leading dimension of the first tensor in the batch (explicit, so Lightning never has to guess)."""
    for part in batch:
        for value in part.values():
            if isinstance(value, Tensor) and value.dim() > 0:
                return int(value.shape[0])
    return 1


def split_loss(loss_output: Any, agent: Any) -> Tuple[Tensor, Dict[str, Any]]:
    """Return ``(scalar loss, named parts to log)`` from ``compute_loss``'s output and the agent's attribute."""
    parts: Dict[str, Any] = {}
    if isinstance(loss_output, Mapping):
        if "loss" not in loss_output:
            raise KeyError(
                f"{type(agent).__name__}.compute_loss returned a dict without a 'loss' entry (keys: {sorted(loss_output)})"
            )
        loss = loss_output["loss"]
        parts.update({name: value for name, value in loss_output.items() if name != "loss"})
    else:
        loss = loss_output
    exposed = getattr(agent, LOSS_PARTS_ATTRIBUTE, None)
    if isinstance(exposed, Mapping):
        parts.update({name: value for name, value in exposed.items() if name != "loss"})
        setattr(agent, LOSS_PARTS_ATTRIBUTE, None)
    if not isinstance(loss, Tensor) or loss.numel() != 1:
        raise TypeError(
            f"{type(agent).__name__}.compute_loss must return a scalar tensor (or a dict with one under 'loss'), "
            f"got {type(loss).__name__}{tuple(loss.shape) if isinstance(loss, Tensor) else ''}"
        )
    return loss.reshape(()), parts


class AgentLightningModule(pl.LightningModule):
    """PyTorch-Lightning wrapper around a NAVSIM agent (``self.agent``)."""

    def __init__(self, agent: torch.nn.Module, log_loss_parts: bool = True):
        super().__init__()
        self.agent = agent
        self._log_loss_parts = log_loss_parts

    def _step(self, batch: Batch, logging_prefix: str) -> Tensor:
        features, targets = batch
        prediction = self.agent.forward(features)
        loss, parts = split_loss(self.agent.compute_loss(features, targets, prediction), self.agent)
        batch_size = _batch_size(batch)
        self.log(
            f"{logging_prefix}/loss", loss, on_step=True, on_epoch=True, prog_bar=True, sync_dist=True,
            batch_size=batch_size,
        )
        if self._log_loss_parts:
            for name, value in parts.items():
                if isinstance(value, Tensor):
                    if value.numel() != 1:
                        continue  # only scalars are loggable; skip diagnostics tensors silently by design
                    value = value.detach().float().reshape(())
                elif not isinstance(value, numbers.Number):
                    continue
                self.log(
                    f"{logging_prefix}/{name}", value, on_step=True, on_epoch=True, sync_dist=True,
                    batch_size=batch_size,
                )
        return loss

    def training_step(self, batch: Batch, batch_idx: int) -> Tensor:
        return self._step(batch, "train")

    def validation_step(self, batch: Batch, batch_idx: int) -> Tensor:
        return self._step(batch, "val")

    def configure_optimizers(self) -> Any:
        return self.agent.get_optimizers()
