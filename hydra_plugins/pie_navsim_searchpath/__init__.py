"""Makes ``agent=pie_agent`` / ``agent=pie_agent_small`` resolve in every Hydra app of the environment, NAVSIM's
``run_training.py`` and ``run_pdm_score*.py`` included, with no copy, ``-cd`` or ``hydra.searchpath`` override.

Hydra imports every module of the ``hydra_plugins`` namespace package and calls each ``SearchPathPlugin``. This
one appends ``pkg://pie_agent.configs``, which holds nothing but ``agent/pie_agent*.yaml``: appended entries come
before a primary config's own ``hydra.searchpath`` (e.g. NAVSIM's ``pkg://navsim.planning.script.config.common``),
so a folder with NAVSIM's file names would shadow NAVSIM's files; this one cannot. Set
``PIE_NAVSIM_HYDRA_SEARCHPATH=0`` to switch it off.
"""
import os

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

PIE_CONFIGS = "pkg://pie_agent.configs"
ENV_SWITCH = "PIE_NAVSIM_HYDRA_SEARCHPATH"


class PIENavsimSearchPathPlugin(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        if os.environ.get(ENV_SWITCH, "1").strip().lower() in ("0", "false", "no", "off"):
            return
        search_path.append(provider="pie-navsim", path=PIE_CONFIGS)
