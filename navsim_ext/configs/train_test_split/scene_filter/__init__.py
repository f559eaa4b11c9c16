"""Scene filters (Hydra group ``train_test_split/scene_filter``)."""
