"""PIE agent configs (Hydra group ``agent``): ``pie_agent`` (paper preset), ``pie_agent_small`` (CPU preset)."""
