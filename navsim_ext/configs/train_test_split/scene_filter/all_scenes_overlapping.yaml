# Every scene start (frame_interval 1): overlapping windows, as navtrain/navtest use. Many more training
# samples per log than `all_scenes`; the natural choice for small synthetic worlds.
defaults:
  - all_scenes
  - _self_

frame_interval: 1
