"""PIE's Hydra configs (``pkg://pie_agent.configs``): only ``agent/pie_agent*.yaml``, so adding this folder to any
Hydra search path (NAVSIM's included) cannot shadow another config. The repository root ``configs`` links here."""
