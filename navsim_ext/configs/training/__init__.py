"""Primary configs of the training CLIs (``run_training``, ``run_dataset_caching``)."""
