# OpenScene `trainval` split, all non-overlapping scenes (NAVSIM's `trainval`).
defaults:
  - scene_filter: all_scenes

data_split: trainval
