"""navsim_ext: NAVSIM-side machinery independent of PIE.

Sub-packages: ``common`` (NAVSIM-compatible dataclasses and the OpenScene scene loader), ``agents``
(agent interface and baseline agents), ``training`` (feature/target cache and Lightning module),
``pdm`` (self-contained PDM scorer), ``maps`` (GPKG-free vector map), ``synthetic`` (procedural
OpenScene-format world), ``cli`` (command-line entry points), ``configs`` (Hydra config tree).
"""

__version__ = "0.1.0"
