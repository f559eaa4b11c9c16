"""Exponential moving average (EMA) of the weights during training, as a Lightning callback.

Lightning >= 2.5 ships ``EMAWeightAveraging`` (a ``torch.optim.swa_utils.AveragedModel`` updated after every
optimiser step, ``ema = decay * ema + (1 - decay) * weights``, buffers such as BatchNorm statistics included).
We use it as is. What it does to checkpoints matters for NAVSIM agents, which load ``checkpoint["state_dict"]``:
there the *average* is stored (so ``agent.initialize()`` gets the EMA weights with no change to the agent), the
raw weights go to ``checkpoint["current_model_state"]`` (``resume=`` continues from them) and validation runs
on the average. When training ends the average is copied into the model (a checkpoint saved after that still
keeps the raw weights: the subclass below).

NAVSIM pins Lightning 2.2.1, which lacks the callback: asking for an EMA there is an error naming the version.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import pytorch_lightning as pl

# Key under which Lightning's weight averaging keeps the raw (not averaged) weights in a checkpoint.
RAW_WEIGHTS_KEY = "current_model_state"

try:
    from pytorch_lightning.callbacks import EMAWeightAveraging
except ImportError:  # Lightning < 2.5 (NAVSIM pins 2.2.1)
    EMAWeightAveraging = None

if EMAWeightAveraging is not None:

    class EMAKeepingRawWeights(EMAWeightAveraging):
        """Lightning's EMA, plus: a checkpoint saved *after* fit (``trainer.save_checkpoint``) still holds the raw
        weights. Lightning copies the average into the model when training ends, so such a checkpoint would
        otherwise store the average twice and a resume would continue from the average."""

        raw_state = None

        def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
            self.raw_state = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}
            super().on_train_end(trainer, pl_module)

        def on_save_checkpoint(self, trainer: pl.Trainer, pl_module: pl.LightningModule,
                               checkpoint: Dict[str, Any]) -> None:
            super().on_save_checkpoint(trainer, pl_module, checkpoint)
            if self.raw_state is not None and RAW_WEIGHTS_KEY in checkpoint:
                checkpoint[RAW_WEIGHTS_KEY] = self.raw_state


def ema_callback(decay: Optional[float], start_step: int = 0) -> Optional[Any]:
    """``EMAKeepingRawWeights(decay)`` updating from optimiser step ``start_step`` on; ``None`` when ``decay`` is None.

    ``decay`` in [0, 1): 0.999 averages over roughly the last 1,000 steps. ValueError for a decay outside that
    range or a negative start; RuntimeError when the installed Lightning has no weight averaging."""
    if decay is None:
        return None
    decay = float(decay)
    if not 0.0 <= decay < 1.0:
        raise ValueError(f"ema_decay={decay}: must be in [0, 1) (e.g. 0.999), or null for no EMA")
    if int(start_step) < 0:
        raise ValueError(f"ema_start_step={start_step}: must be >= 0")
    if EMAWeightAveraging is None:
        raise RuntimeError(
            f"ema_decay={decay} needs pytorch-lightning >= 2.5 (EMAWeightAveraging); installed: {pl.__version__}. "
            "Set ema_decay=null or upgrade Lightning."
        )
    return EMAKeepingRawWeights(decay=decay, update_starting_at_step=int(start_step) or None)


__all__ = ["ema_callback", "RAW_WEIGHTS_KEY"]
