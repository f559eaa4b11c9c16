# Logs written by `navsim_ext.synthetic` into navsim_logs/<data_split>; every scene start (frame_interval 1).
# Override the folder with `train_test_split.data_split=<name>`.
defaults:
  - scene_filter: all_scenes_overlapping

data_split: synthetic
