# OpenScene `mini` split (navsim_logs/mini, sensor_blobs/mini), all non-overlapping scenes (NAVSIM's `mini`).
defaults:
  - scene_filter: all_scenes

data_split: mini
