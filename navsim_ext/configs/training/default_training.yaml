# Primary config of `pie-navsim-train` (navsim_ext.cli.run_training) and `pie-navsim-cache`
# (navsim_ext.cli.run_dataset_caching); keys mirror NAVSIM's config/training/default_training.yaml.
# Differences: force_cache_computation defaults to false (reuse the cache), accelerator/strategy/precision
# default to auto/auto/32-true (CPU friendly), train/val logs are split automatically when not given,
# plus keys for resume, checkpoints, loggers and named loss logging.
hydra:
  run:
    dir: ${output_dir}
  output_subdir: ${output_dir}/code/hydra
  searchpath:                       # agent/, train_test_split/ and default_dataset_paths live here
    - pkg://navsim_ext.configs
    - pkg://pie_agent.configs       # agent=pie_agent / pie_agent_small
  job:
    chdir: False

defaults:
  - default_dataset_paths
  - train_test_split: mini
  - agent: ego_status_mlp_agent
  - _self_

experiment_name: training
date_format: '%Y.%m.%d.%H.%M.%S'
experiment_uid: ${now:${date_format}}
output_dir: ${navsim_exp_root}/${experiment_name}/${experiment_uid}

cache_path: ${navsim_exp_root}/training_cache
use_cache_without_dataset: false   # read samples from cache_path only (no SceneLoader; scene filter ignored)
force_cache_computation: false     # NAVSIM: true. Ours: compute only missing cache files
seed: 0                            # pl.seed_everything(seed, workers=True)

# Train/val split by log name. NAVSIM takes both lists from default_train_val_test_log_split.yaml. Here:
# both null -> the available logs are split deterministically (by hash of the name), val_log_fraction to
# val; one given -> the other is the complement; both given -> used as is (intersected with the filter).
train_logs: null
val_logs: null
val_log_fraction: 0.1

resume: null          # path of a checkpoint (e.g. <old output_dir>/checkpoints/last.ckpt) to resume from
log_loss_parts: true  # log compute_loss dict entries / agent.last_loss_parts as <prefix>/<name>
# EMA of the weights (Lightning >= 2.5 EMAWeightAveraging): validation and each checkpoint's state_dict use
# the average (what agent.initialize() loads); the raw weights are kept under current_model_state for resume.
ema_decay: null       # e.g. 0.999 (about the last 1,000 steps); null = off
ema_start_step: 0     # first optimiser step that updates the average (it starts as a copy of the weights)

checkpoint:           # ModelCheckpoint in ${output_dir}/checkpoints: epoch=NNN.ckpt every n epochs + last.ckpt
  every_n_epochs: 1
  save_top_k: -1      # -1 keeps every epoch's file
  save_last: true

loggers:
  csv: true           # ${output_dir}/csv/metrics.csv
  tensorboard: true   # ${output_dir}/tensorboard, only if tensorboard (or tensorboardX) is importable
  learning_rate: true # LearningRateMonitor (per step)

caching:              # run_dataset_caching only
  num_workers: 0      # >1: processes over log chunks; 0/1: in this process

dataloader:
  params:
    batch_size: 64      # samples per batch
    num_workers: 2      # NAVSIM: 4
    pin_memory: true    # dropped when CUDA is unavailable
    prefetch_factor: 2  # dropped when num_workers is 0

trainer:
  params:
    max_epochs: 100
    check_val_every_n_epoch: 1
    val_check_interval: 1.0
    limit_train_batches: 1.0
    limit_val_batches: 1.0
    accelerator: auto     # NAVSIM: gpu
    devices: auto
    strategy: auto        # NAVSIM: ddp; set ddp for several devices
    precision: 32-true    # NAVSIM: 16-mixed (GPU); bf16-mixed works on CPU
    num_nodes: 1
    num_sanity_val_steps: 0
    fast_dev_run: false
    accumulate_grad_batches: 1
    gradient_clip_val: 0.0
    gradient_clip_algorithm: norm
    enable_progress_bar: true
    log_every_n_steps: 10
    default_root_dir: ${output_dir}
