# PIE planner (paper preset, 68.5M parameters): `agent=pie_agent`. See docs/pie_agent.md.
# `config` is a PIEConfig mapping: `preset` (paper|small|tiny|diffusiondrive|transfuser) + any field override,
# e.g. `agent.config.anchor_path=/data/anchors.npz agent.config.lr=1e-4`.
_target_: pie_agent.agent.PIEAgent
_convert_: 'all'

trajectory_sampling:
  _target_: navsim_ext.compat.TrajectorySampling   # nuPlan's class inside a NAVSIM install, ours otherwise
  _convert_: 'all'
  time_horizon: 4
  interval_length: 0.5
config:
  preset: paper
  anchor_path: null      # .npz from `python -m pie_agent.cli.cluster_anchors`; null = built-in arcs
  lr: 2.0e-4             # AdamW (paper Sec. IV-A)
  weight_decay: 0.01
checkpoint_path: null    # Lightning checkpoint (or plain state dict) loaded by initialize()
scheduler: cosine        # cosine (per epoch, to scheduler_epochs) | warmup_cosine (per step) | none
scheduler_epochs: ${oc.select:trainer.params.max_epochs,100}
scheduler_steps: 0       # warmup_cosine: steps of the whole schedule (> warmup_steps)
warmup_steps: 0
min_lr_ratio: 0.05       # warmup_cosine: final lr / peak lr
device: cpu              # inference device for initialize()/compute_trajectory: cpu | cuda | auto
inference_seed: 0        # fixed diffusion noise per call (null = random each call)
require_map: true        # BEV semantic targets need the map; false = boxes only
visualization_every_n_steps: 0   # >0: training PNGs every n steps
visualization_dir: null          # default <output_dir>/visualizations
