# Every scene of the split's logs, NAVSIM's `all_scenes` filter. `navsim_ext.compat.SceneFilter` is NAVSIM's
# class when navsim is installed and ours otherwise, so this node builds the loader's own type in both worlds.
_target_: navsim_ext.compat.SceneFilter
_convert_: 'all'

num_history_frames: 4   # past frames incl. the current one, 2 Hz (4 = 1.5 s of history)
num_future_frames: 10   # future frames, 2 Hz (10 = 5 s)
frame_interval: null    # frames between scene starts; null = num_frames (non-overlapping scenes)
has_route: true         # only scenes whose current frame has roadblock ids
max_scenes: null        # stop after this many scenes (null = all)
log_names: null         # restrict to these logs (null = all logs of the split)
tokens: null            # restrict to these initial tokens (null = all)
