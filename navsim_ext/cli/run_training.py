"""Train any NAVSIM agent (mirrors ``navsim/planning/script/run_training.py``).

    pie-navsim-train agent=ego_status_mlp_agent train_test_split=mini experiment_name=ego_mlp \
        trainer.params.max_epochs=10 dataloader.params.batch_size=32

Same flow as NAVSIM: seed -> ``instantiate(cfg.agent)`` -> ``AgentLightningModule`` -> datasets (scene
loader + cache, or cache only) -> ``pl.Trainer(**cfg.trainer.params)`` -> ``fit``. Added here: a checkpoint
every epoch, CSV (+ TensorBoard when importable) loggers, ``resume=<ckpt>``, an optional EMA of the weights
(``ema_decay``), DataLoader options sanitised for CPU. Config: ``navsim_ext/configs/training/default_training.yaml``;
see ``docs/training.md``.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional

import hydra
import pytorch_lightning as pl
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader

from navsim_ext.training.data_setup import build_datasets
from navsim_ext.training.lightning_module import AgentLightningModule
from navsim_ext.training.weight_averaging import ema_callback

logger = logging.getLogger(__name__)

# A path relative to this file, not "pkg://...": Hydra 1.2 (a stock NAVSIM install) resolves only that here.
CONFIG_PATH = "../configs/training"
CONFIG_NAME = "default_training"


@dataclass
class TrainingRun:
    """What one ``run_training`` call produced (returned for scripts and tests)."""

    trainer: pl.Trainer
    lightning_module: AgentLightningModule
    train_data: torch.utils.data.Dataset
    val_data: torch.utils.data.Dataset
    output_dir: Path
    checkpoint_dir: Path


def dataloader_kwargs(params: Any) -> Dict[str, Any]:
    """``cfg.dataloader.params`` as DataLoader kwargs, minus options that error or warn on this machine."""
    kwargs = dict(OmegaConf.to_container(params, resolve=True)) if isinstance(params, DictConfig) else dict(params)
    if int(kwargs.get("num_workers", 0)) == 0:
        kwargs.pop("prefetch_factor", None)  # torch raises for prefetch_factor without worker processes
        kwargs.pop("persistent_workers", None)
    if kwargs.get("pin_memory") and not torch.cuda.is_available():
        kwargs["pin_memory"] = False
    return kwargs


def tensorboard_available() -> bool:
    return any(importlib.util.find_spec(name) is not None for name in ("tensorboard", "tensorboardX"))


def build_loggers(cfg: DictConfig, output_dir: Path) -> List[Any]:
    from pytorch_lightning.loggers import CSVLogger, TensorBoardLogger

    loggers: List[Any] = []
    options = cfg.get("loggers", {}) or {}
    if options.get("csv", True):
        loggers.append(CSVLogger(save_dir=str(output_dir), name="csv", version=""))
    if options.get("tensorboard", True):
        if tensorboard_available():
            loggers.append(TensorBoardLogger(save_dir=str(output_dir), name="tensorboard", version=""))
        else:
            logger.info("tensorboard is not installed: logging to CSV only")
    return loggers


def build_callbacks(cfg: DictConfig, agent: Any, checkpoint_dir: Path, has_logger: bool) -> List[pl.Callback]:
    from pytorch_lightning.callbacks import LearningRateMonitor, ModelCheckpoint

    options = cfg.get("checkpoint", {}) or {}
    callbacks: List[pl.Callback] = [
        ModelCheckpoint(
            dirpath=str(checkpoint_dir),
            filename="epoch={epoch:03d}",
            auto_insert_metric_name=False,
            every_n_epochs=int(options.get("every_n_epochs", 1)),
            save_top_k=int(options.get("save_top_k", -1)),
            save_last=bool(options.get("save_last", True)),
        )
    ]
    if has_logger and (cfg.get("loggers", {}) or {}).get("learning_rate", True):
        callbacks.append(LearningRateMonitor(logging_interval="step"))
    ema = ema_callback(cfg.get("ema_decay", None), int(cfg.get("ema_start_step", 0) or 0))
    if ema is not None:
        callbacks.append(ema)
    return callbacks + list(agent.get_training_callbacks())


def run_training(cfg: DictConfig, show_progress: bool = True) -> TrainingRun:
    """Train ``cfg.agent`` as configured; see module docstring."""
    pl.seed_everything(int(cfg.seed), workers=True)
    output_dir = Path(str(cfg.output_dir))
    checkpoint_dir = output_dir / "checkpoints"
    logger.info("results in %s", output_dir)

    agent = instantiate(cfg.agent)
    lightning_module = AgentLightningModule(agent=agent, log_loss_parts=bool(cfg.get("log_loss_parts", True)))
    train_data, val_data = build_datasets(cfg, agent, show_progress=show_progress)
    if len(train_data) == 0:
        raise ValueError(
            f"no training samples: split {cfg.train_test_split.get('data_split')} at {cfg.get('navsim_log_path')} "
            f"(cache {cfg.get('cache_path')}) yields no scenes in the training logs"
        )
    logger.info("training samples: %d, validation samples: %d", len(train_data), len(val_data))

    loader_kwargs = dataloader_kwargs(cfg.dataloader.params)
    train_loader = DataLoader(train_data, shuffle=True, **loader_kwargs)
    val_loader = DataLoader(val_data, shuffle=False, **loader_kwargs) if len(val_data) > 0 else None
    if val_loader is None:
        logger.warning("validation split is empty: training without validation")

    loggers = build_loggers(cfg, output_dir)
    trainer_params = OmegaConf.to_container(cfg.trainer.params, resolve=True)
    if val_loader is None:
        trainer_params["limit_val_batches"] = 0
    trainer = pl.Trainer(
        **trainer_params,
        callbacks=build_callbacks(cfg, agent, checkpoint_dir, has_logger=bool(loggers)),
        logger=loggers if loggers else False,
    )
    resume: Optional[str] = cfg.get("resume", None)
    if resume is not None and resume != "last" and not Path(str(resume)).is_file():
        raise FileNotFoundError(f"resume checkpoint {resume} does not exist")
    trainer.fit(model=lightning_module, train_dataloaders=train_loader, val_dataloaders=val_loader, ckpt_path=resume)
    return TrainingRun(trainer, lightning_module, train_data, val_data, output_dir, checkpoint_dir)


@hydra.main(config_path=CONFIG_PATH, config_name=CONFIG_NAME, version_base=None)
def main(cfg: DictConfig) -> None:
    """Console entry point ``pie-navsim-train`` (Hydra parses the command line)."""
    if os.environ.get("LOCAL_RANK", "0") != "0":
        # A DDP worker re-launched by Lightning: its ${now:...} differs from rank 0's, but Lightning passes
        # rank 0's run dir as hydra.run.dir, so take output_dir from there to share checkpoints and logs.
        from hydra.core.hydra_config import HydraConfig

        OmegaConf.set_struct(cfg, False)
        cfg.output_dir = HydraConfig.get().runtime.output_dir
    run_training(cfg)


if __name__ == "__main__":
    main()
