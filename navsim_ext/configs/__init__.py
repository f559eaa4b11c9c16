"""Hydra config tree of our entry points (``pkg://navsim_ext.configs``): primary configs, baseline agents, splits.

Not meant for NAVSIM's search path: its ``agent/``, ``train_test_split/`` and ``default_dataset_paths`` carry NAVSIM's
names and would shadow NAVSIM's own files there. PIE's agent configs live in ``pkg://pie_agent.configs``."""
