# Primary config of `python -m navsim_ext.cli.run_pdm_score_from_submission` (NAVSIM's
# default_run_pdm_score_from_submission.yaml). Scores the first-stage predictions of a submission pickle (v2 or v1
# layout) with one-stage semantics. The split (scene filter over navsim_log_path) is used when its logs exist:
# then tokens missing from the submission become failed rows and extra tokens are reported; otherwise the
# submission's own tokens are scored.
hydra:
  run:
    dir: ${output_dir}
  output_subdir: ${output_dir}/code/hydra
  searchpath:
    - pkg://navsim_ext.configs
  job:
    chdir: False

defaults:
  - default_dataset_paths
  - default_scoring_common
  - train_test_split: mini
  - _self_

experiment_name: pdm_score_from_submission
date_format: '%Y.%m.%d.%H.%M.%S'
experiment_uid: ${now:${date_format}}
output_dir: ${navsim_exp_root}/${experiment_name}/${experiment_uid}

submission_file_path: ???   # path to submission.pkl
use_split: auto             # auto: the split when navsim_log_path exists; true: require it; false: ignore it
