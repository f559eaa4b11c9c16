"""Hydra config of run_metric_caching."""
