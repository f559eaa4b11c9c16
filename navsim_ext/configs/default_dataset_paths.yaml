# Data locations, as NAVSIM's default_dataset_paths.yaml, read from the same environment variables. Unlike
# NAVSIM a missing variable is not an error: it falls back to NAVSIM's documented workspace layout under ~.
# Override any key on the command line, e.g. `navsim_log_path=/data/logs/train`.
openscene_data_root: ${oc.env:OPENSCENE_DATA_ROOT,${oc.env:HOME,.}/navsim_workspace/dataset}
navsim_exp_root: ${oc.env:NAVSIM_EXP_ROOT,${oc.env:HOME,.}/navsim_workspace/exp}

navsim_log_path: ${openscene_data_root}/navsim_logs/${train_test_split.data_split}          # log pickles
original_sensor_path: ${openscene_data_root}/sensor_blobs/${train_test_split.data_split}    # camera/LiDAR blobs
synthetic_sensor_path: ${openscene_data_root}/navhard_two_stage/sensor_blobs               # v2 two-stage only
synthetic_scenes_path: ${openscene_data_root}/navhard_two_stage/synthetic_scene_pickles    # v2 two-stage only
metric_cache_path: ${navsim_exp_root}/metric_cache
