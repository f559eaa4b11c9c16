"""Command-line entry points (Hydra mains mirroring NAVSIM's ``navsim/planning/script/run_*.py``)."""
