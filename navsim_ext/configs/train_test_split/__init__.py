"""Data splits (Hydra group ``train_test_split``): a ``scene_filter`` node plus the ``data_split`` folder name."""
