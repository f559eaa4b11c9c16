"""Hydra config tree (``pkg://navsim_ext.configs``); the repository root ``configs`` links here."""
