# Primary config of `python -m navsim_ext.cli.run_pdm_score` (NAVSIM's default_run_pdm_score.yaml, one-stage).
# Scores `agent` on every scene of `train_test_split` against the metric caches in `metric_cache_path`, or,
# with `trajectories_file=...`, the trajectories of that file on the same split.
hydra:
  run:
    dir: ${output_dir}
  output_subdir: ${output_dir}/code/hydra
  searchpath:
    - pkg://navsim_ext.configs
    - pkg://pie_agent.configs       # agent=pie_agent / pie_agent_small
  job:
    chdir: False

defaults:
  - default_dataset_paths
  - default_scoring_common
  - train_test_split: mini
  - agent: constant_velocity_agent
  - _self_

experiment_name: pdm_score
date_format: '%Y.%m.%d.%H.%M.%S'
experiment_uid: ${now:${date_format}}
output_dir: ${navsim_exp_root}/${experiment_name}/${experiment_uid}

trajectories_file: null   # .npz (tokens, poses[, interval_length]) or .json; replaces the agent when set
