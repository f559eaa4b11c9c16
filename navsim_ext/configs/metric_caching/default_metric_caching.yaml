# Primary config of `python -m navsim_ext.cli.run_metric_caching` (NAVSIM's default_metric_caching.yaml): builds
# <metric_cache_path>/<log>/unknown/<token>/metric_cache.pkl for every scene of `train_test_split` from the logs
# and the vector maps under $NUPLAN_MAPS_ROOT, plus the index metadata/<name>_metadata_node_0.csv.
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
  - train_test_split: mini
  - _self_

force_feature_computation: false   # NAVSIM: true. Ours: keep existing valid caches (resume); true rebuilds all
version: v2                        # v2 caches (EPDMS) or v1 (PDMS: 51-frame observation, no lights / human)
worker: process                    # process | sequential | ray
max_number_of_workers: null
ray_address: null
verbose: true

output_dir: ${metric_cache_path}/metadata
