"""Pipeline training steps: feature cache + training of an agent with the generic ``navsim_ext`` training CLI.

No PIE-specific loop: the Hydra config of ``navsim_ext/configs/training/default_training.yaml`` is composed with
overrides, ``run_dataset_caching`` fills the feature cache (missing files only) and ``run_training`` trains;
a killed run resumes from ``checkpoints/last.ckpt`` (Lightning restores the epoch, optimiser and the
``max_time`` timer). After training ``checkpoints/last.ckpt`` is rewritten with the final state, because a
``max_time`` stop in the middle of an epoch leaves it at the previous epoch's end.
"""
from __future__ import annotations

import csv
import os
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence

FINAL_CHECKPOINT = "last.ckpt"  # the weights the agents load
VAL_LOG_FRACTION = 0.05  # share of the training logs held out for validation (hash split, navsim_ext.training.log_split)
PRECISIONS = ("32-true", "bf16-mixed", "16-mixed")  # Lightning precisions PIE training accepts (plus "auto")


def training_cfg(root: Path, work: Path, agent: str, scene_filter: Mapping[str, Any], extra: Sequence[str],
                 resume: Optional[str] = None, experiment: Optional[str] = None):
    """Compose ``default_training`` for ``agent`` on the synthetic world at ``root``; run dir
    ``work/<experiment>/run`` (experiment defaults to the agent's name; the feature cache is per agent)."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    overrides = [f"openscene_data_root={root}", f"navsim_exp_root={work}", "train_test_split=synthetic",
                 f"agent={agent}", f"experiment_name={experiment or agent}", "experiment_uid=run",
                 f"val_log_fraction={VAL_LOG_FRACTION}",
                 "trainer.params.enable_progress_bar=true", *extra]
    with initialize_config_module(config_module="navsim_ext.configs.training", version_base=None):
        cfg = compose(config_name="default_training", overrides=overrides)
    OmegaConf.set_struct(cfg, False)
    cfg.train_test_split.scene_filter = OmegaConf.create(dict(scene_filter))
    cfg.cache_path = str(work / f"cache_{agent}")
    cfg.resume = resume
    return cfg


def metrics_rows(output_dir: Path) -> List[Dict[str, str]]:
    """Rows of the CSV logger's ``<output_dir>/csv/metrics.csv`` ([] before the first log)."""
    path = Path(output_dir) / "csv" / "metrics.csv"
    if not path.is_file():
        return []
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def cache_features(cfg, workers: int) -> Dict[str, Any]:
    """Feature/target cache of ``cfg.agent`` (missing files only); returns counts and seconds."""
    from navsim_ext.cli.run_dataset_caching import run_dataset_caching

    start = time.perf_counter()
    cfg.caching.num_workers = workers
    counts = run_dataset_caching(cfg)
    return {"cache_path": str(cfg.cache_path), "computed": int(counts["computed"]), "reused": int(counts["reused"]),
            "caching_s": round(time.perf_counter() - start, 1)}


def training_threads() -> int:
    """Cores this process may use: the pipeline's scripts set OMP_NUM_THREADS=1 for their worker pools, which
    would leave torch's training step on one core (measured: 2.1 s vs 1.5 s per PIE small step on 2 cores)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def train(cfg) -> Dict[str, Any]:
    """``run_training(cfg)`` with torch on every available core -> checkpoint path, steps, epochs, first/last
    epoch loss, seconds."""
    import torch

    from navsim_ext.cli.run_training import run_training

    start, load_start = time.perf_counter(), os.getloadavg()[0]
    threads, cores = torch.get_num_threads(), training_threads()
    torch.set_num_threads(cores)
    try:
        run = run_training(cfg)
    finally:
        torch.set_num_threads(threads)
    final = Path(run.checkpoint_dir) / FINAL_CHECKPOINT
    run.trainer.save_checkpoint(str(final))  # full state: resuming from it stops at once (budget spent)
    epoch_losses = [float(row["train/loss_epoch"]) for row in metrics_rows(run.output_dir)
                    if row.get("train/loss_epoch")]
    return {"checkpoint": str(final), "output_dir": str(run.output_dir),
            "train_loss_epoch_first": epoch_losses[0] if epoch_losses else None,
            "train_loss_epoch_last": epoch_losses[-1] if epoch_losses else None,
            "training_s": round(time.perf_counter() - start, 1), "steps": int(run.trainer.global_step),
            "epochs": int(run.trainer.current_epoch), "train_samples": len(run.train_data),
            "val_samples": len(run.val_data), "torch_threads": cores,
            # 1-min load around training: the wall time above depends on what else shared the cores
            "load_average_start_end": [round(load_start, 2), round(os.getloadavg()[0], 2)],
            "precision": str(cfg.trainer.params.get("precision", "32-true"))}


def last_checkpoint(work: Path, experiment: str) -> Optional[str]:
    """``work/<experiment>/run/checkpoints/last.ckpt`` if a previous (killed) run left one, else None."""
    path = Path(work) / experiment / "run" / "checkpoints" / "last.ckpt"
    return str(path) if path.is_file() else None


def training_precision(requested: str = "auto") -> str:
    """Lightning precision for PIE training. ``auto``: ``16-mixed`` on a CUDA device, ``bf16-mixed`` on a CPU
    whose oneDNN has bf16 kernels (AVX512-BF16 / AMX: a PIE small step on 2 cores 1.10 -> 0.78 s), else
    ``32-true`` (emulated bf16 would be slower than float32)."""
    if requested != "auto":
        if requested not in PRECISIONS:
            raise ValueError(f"precision {requested!r}: choose auto or one of {PRECISIONS}")
        return requested
    import torch

    if torch.cuda.is_available():
        return "16-mixed"
    return "bf16-mixed" if cpu_has_bf16_kernels() else "32-true"


def cpu_has_bf16_kernels() -> bool:
    """Whether this CPU's oneDNN runs bf16 natively (AVX512-BF16 / AMX)."""
    import torch

    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # older torch builds without the query
        return False


def cpu_model() -> Optional[str]:
    """The CPU's model name (Linux ``/proc/cpuinfo``), None where unreadable: training time per step differs by
    3-4x between the machines this bench has run on, so a result names the one it ran on."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def ego_mlp_overrides(epochs: int) -> List[str]:
    return [f"trainer.params.max_epochs={epochs}", "dataloader.params.batch_size=64", "dataloader.params.num_workers=0",
            "checkpoint.save_top_k=1"]


def pie_overrides(preset: str, anchors: str, lr: float, minutes: float, batch_size: int,
                  visualization_every_n_steps: int = 100, steps: int = 0, warmup_steps: int = 0,
                  precision: str = "32-true", gradient_clip: float = 0.0, keep_checkpoints: bool = False) -> List[str]:
    """PIE under a budget, one epoch checkpoint kept (every one with ``keep_checkpoints``, for a learning curve;
    ~145 MB each for the small preset): ``steps`` > 0 trains that many optimiser steps with a per-step
    warm-up + cosine lr (reproducible whatever else runs on the machine); otherwise ``minutes`` of wall time
    (``max_time``) at a constant lr. ``precision``: a Lightning precision (see :func:`training_precision`);
    ``gradient_clip`` > 0 clips the global gradient norm (PIE small's is ~100-400 per batch of 8)."""
    if steps > 0:
        budget = ["trainer.params.max_epochs=-1", f"+trainer.params.max_steps={steps}",
                  "agent.scheduler=warmup_cosine", f"agent.scheduler_steps={steps}",
                  f"agent.warmup_steps={min(warmup_steps, steps - 1)}"]
    else:
        budget = ["agent.scheduler=none", "trainer.params.max_epochs=10000",
                  f"+trainer.params.max_time={{minutes: {minutes}}}"]
    return [f"agent.config.preset={preset}", f"agent.config.anchor_path={anchors}", f"agent.config.lr={lr}",
            *budget, f"agent.visualization_every_n_steps={visualization_every_n_steps}",
            f"trainer.params.precision={training_precision(precision)}",
            f"trainer.params.gradient_clip_val={float(gradient_clip)}",
            f"dataloader.params.batch_size={batch_size}", "dataloader.params.num_workers=1",
            "trainer.params.log_every_n_steps=5", f"checkpoint.save_top_k={-1 if keep_checkpoints else 1}"]


__all__ = ["training_cfg", "cache_features", "train", "last_checkpoint", "metrics_rows", "ego_mlp_overrides",
           "pie_overrides", "training_precision", "cpu_model", "cpu_has_bf16_kernels", "PRECISIONS",
           "VAL_LOG_FRACTION", "FINAL_CHECKPOINT"]
