# OpenScene `test` split, all non-overlapping scenes (NAVSIM's `test`).
defaults:
  - scene_filter: all_scenes

data_split: test
