"""pie_agent: the PIE planner (Bidirectional Mamba Fusion, Reasoning-Enhanced Decoder,
action-driven anchor selection, truncated diffusion head, Action-Motion Interaction) as a NAVSIM agent."""
