"""The one NAVSIM seam: the real ``navsim``/``nuplan`` classes when both import, our own otherwise.

Code that must run unchanged here and inside a stock NAVSIM install imports the agent interface and data
model from this module only::

    from navsim_ext.compat import AbstractAgent, AgentInput, SensorConfig, Trajectory, TrajectorySampling

``HAVE_NAVSIM`` says which branch was taken, ``NAVSIM_MAJOR`` is 2 (``AbstractAgent.__init__`` takes
``trajectory_sampling``) or 1, and :func:`abstract_agent_init_kwargs` builds the base-class arguments for
either. Set ``NAVSIM_EXT_USE_OWN=1`` to force our classes even where navsim is installed.
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import warnings
from typing import Any, Dict, Optional

_DATACLASS_NAMES = (
    "AgentInput",
    "Annotations",
    "Camera",
    "Cameras",
    "EgoStatus",
    "Frame",
    "Lidar",
    "PDMResults",
    "Scene",
    "SceneFilter",
    "SceneMetadata",
    "SensorConfig",
    "Trajectory",
)
_ENUM_NAMES = ("StateSE2Index", "BoundingBoxIndex", "LidarIndex", "SceneFrameType")

__all__ = (
    ("HAVE_NAVSIM", "NAVSIM_MAJOR", "NAVSIM_IMPORT_ERROR", "abstract_agent_init_kwargs")
    + ("AbstractAgent", "AbstractFeatureBuilder", "AbstractTargetBuilder", "SceneLoader", "TrajectorySampling")
    + ("scene_loader_class",)
    + _DATACLASS_NAMES
    + _ENUM_NAMES
)


def _import_navsim() -> Dict[str, Any]:
    """All seam names from navsim/nuplan; raises ImportError (or what a broken install raises) if unavailable."""
    agent_module = importlib.import_module("navsim.agents.abstract_agent")
    builders = importlib.import_module("navsim.planning.training.abstract_feature_target_builder")
    dataclasses = importlib.import_module("navsim.common.dataclasses")
    dataloader = importlib.import_module("navsim.common.dataloader")
    enums = importlib.import_module("navsim.common.enums")
    sampling = importlib.import_module("nuplan.planning.simulation.trajectory.trajectory_sampling")
    names: Dict[str, Any] = {
        "AbstractAgent": agent_module.AbstractAgent,
        "AbstractFeatureBuilder": builders.AbstractFeatureBuilder,
        "AbstractTargetBuilder": builders.AbstractTargetBuilder,
        "SceneLoader": dataloader.SceneLoader,
        "TrajectorySampling": sampling.TrajectorySampling,
    }
    for name in _DATACLASS_NAMES:
        names[name] = getattr(dataclasses, name)
    from navsim_ext.common import enums as own_enums

    for name in _ENUM_NAMES:  # SceneFrameType only exists in v2
        names[name] = getattr(enums, name, getattr(own_enums, name))
    return names


def _import_own() -> Dict[str, Any]:
    from navsim_ext.agents.abstract_agent import AbstractAgent
    from navsim_ext.agents.abstract_builders import AbstractFeatureBuilder, AbstractTargetBuilder
    from navsim_ext.common import dataclasses, enums
    from navsim_ext.common.loader import SceneLoader

    names: Dict[str, Any] = {
        "AbstractAgent": AbstractAgent,
        "AbstractFeatureBuilder": AbstractFeatureBuilder,
        "AbstractTargetBuilder": AbstractTargetBuilder,
        "SceneLoader": SceneLoader,
        "TrajectorySampling": dataclasses.TrajectorySampling,
    }
    names.update({name: getattr(dataclasses, name) for name in _DATACLASS_NAMES})
    names.update({name: getattr(enums, name) for name in _ENUM_NAMES})
    return names


def _choose() -> "tuple[bool, Optional[str], Dict[str, Any]]":
    if os.environ.get("NAVSIM_EXT_USE_OWN", "") not in ("", "0"):
        return False, "NAVSIM_EXT_USE_OWN is set", _import_own()
    try:
        return True, None, _import_navsim()
    except ImportError as err:  # the normal case without a NAVSIM install
        return False, f"{type(err).__name__}: {err}", _import_own()
    except Exception as err:  # an installed but broken navsim/nuplan (e.g. numpy too new for it)
        if importlib.util.find_spec("navsim") is not None:
            warnings.warn(f"navsim is installed but failed to import ({err!r}); using navsim_ext's own classes")
        return False, f"{type(err).__name__}: {err}", _import_own()


HAVE_NAVSIM, NAVSIM_IMPORT_ERROR, _names = _choose()

AbstractAgent = _names["AbstractAgent"]
AbstractFeatureBuilder = _names["AbstractFeatureBuilder"]
AbstractTargetBuilder = _names["AbstractTargetBuilder"]
SceneLoader = _names["SceneLoader"]
TrajectorySampling = _names["TrajectorySampling"]
AgentInput = _names["AgentInput"]
Annotations = _names["Annotations"]
Camera = _names["Camera"]
Cameras = _names["Cameras"]
EgoStatus = _names["EgoStatus"]
Frame = _names["Frame"]
Lidar = _names["Lidar"]
PDMResults = _names["PDMResults"]
Scene = _names["Scene"]
SceneFilter = _names["SceneFilter"]
SceneMetadata = _names["SceneMetadata"]
SensorConfig = _names["SensorConfig"]
Trajectory = _names["Trajectory"]
StateSE2Index = _names["StateSE2Index"]
BoundingBoxIndex = _names["BoundingBoxIndex"]
LidarIndex = _names["LidarIndex"]
SceneFrameType = _names["SceneFrameType"]
del _names


def _navsim_major() -> int:
    parameters = inspect.signature(AbstractAgent.__init__).parameters
    return 2 if "trajectory_sampling" in parameters else 1


NAVSIM_MAJOR = _navsim_major()


def scene_loader_class(map_root: Optional[str] = None) -> Any:
    """The ``SceneLoader`` for logs whose maps lie in ``map_root`` (default ``$NUPLAN_MAPS_ROOT``).

    navsim's when it is installed, unless the root is set and holds no ``nuplan-maps-v1.0.json``: navsim's ``Scene``
    reads maps only through nuPlan and asserts nuPlan's four location names, so logs on our vector maps (a synthetic
    world's ``maps/``) need our loader even inside a NAVSIM install. Agents get our ``AgentInput`` then, which has
    navsim's fields.
    """
    if not HAVE_NAVSIM:
        return SceneLoader
    from navsim_ext.common.map_api import is_nuplan_map_root

    root = map_root if map_root is not None else os.environ.get("NUPLAN_MAPS_ROOT")
    if not root or is_nuplan_map_root(root):
        return SceneLoader
    from navsim_ext.common.loader import SceneLoader as OwnSceneLoader

    return OwnSceneLoader


def abstract_agent_init_kwargs(trajectory_sampling: Any, requires_scene: bool = False) -> Dict[str, Any]:
    """Keyword arguments for ``AbstractAgent.__init__`` under the active NAVSIM major version.

    v1's base class takes no sampling; an agent meant for both should also keep ``self._trajectory_sampling``
    itself (v1's default ``compute_trajectory`` uses the dataclass default of 4 s / 0.5 s).
    """
    if NAVSIM_MAJOR >= 2:
        return {"trajectory_sampling": trajectory_sampling, "requires_scene": requires_scene}
    return {"requires_scene": requires_scene}
