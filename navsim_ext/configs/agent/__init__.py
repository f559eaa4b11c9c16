"""Agent configs (Hydra group ``agent``)."""
