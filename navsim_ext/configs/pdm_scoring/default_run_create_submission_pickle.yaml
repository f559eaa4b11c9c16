# Primary config of `python -m navsim_ext.cli.run_create_submission_pickle` (NAVSIM's
# default_run_create_submission_pickle.yaml): runs `agent` on every scene of `train_test_split` and writes
# ${output_dir}/submission.pkl, loadable by a machine with only the official navsim installed.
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
  - train_test_split: mini
  - agent: constant_velocity_agent
  - _self_

experiment_name: submission
date_format: '%Y.%m.%d.%H.%M.%S'
experiment_uid: ${now:${date_format}}
output_dir: ${navsim_exp_root}/${experiment_name}/${experiment_uid}

submission_version: v2      # v2: first/second_stage_predictions; v1: predictions
verbose: true

"team_name": ???     # The team name
"authors": ???       # The team members
"email": ???         # email of the corresponding team member
"institution": ???   # affiliation of the team
"country": ???       # country or region of the team, e.g. China
