"""Synthetic OpenScene-format world: procedural maps, traffic, an expert ego, camera/LiDAR rendering, writers.

``python -m navsim_ext.cli.synthetic --out DIR --scenes N --seed S`` writes a dataset; see docs/synthetic_world.md.
Pipeline per log: ``scenario.plan_log`` (site, route, situation, agents) -> ``world.simulate`` (10 Hz IDM traffic +
expert) -> ``generator.generate_log`` (2 Hz OpenScene frame dicts, ``render`` cameras, ``lidar`` ray casting).
"""
from __future__ import annotations

from navsim_ext.synthetic.generator import GeneratorConfig, generate, generate_log
from navsim_ext.synthetic.layouts import MAP_NAMES, build_town

__all__ = ["GeneratorConfig", "generate", "generate_log", "MAP_NAMES", "build_town"]
