"""navsim_ext.compat: our classes without navsim/nuplan, theirs (stand-in fakes here) when both import."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))

# Builds stand-in navsim/nuplan packages in sys.modules, then imports the seam and reports what it chose.
FAKE_NAVSIM = textwrap.dedent(
    """
    import json, os, sys, types

    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        sys.modules[name] = mod
        return mod

    def fake(name):
        return type(name, (), {"__module__": "fake_navsim"})

    V1 = os.environ.get("FAKE_NAVSIM_V1") == "1"
    for pkg in ["navsim", "navsim.agents", "navsim.common", "navsim.planning", "navsim.planning.training",
                "nuplan", "nuplan.planning", "nuplan.planning.simulation", "nuplan.planning.simulation.trajectory"]:
        module(pkg).__path__ = []
    if V1:
        def agent_init(self, requires_scene=False): pass
    else:
        def agent_init(self, trajectory_sampling, requires_scene=False): pass
    module("navsim.agents.abstract_agent",
           AbstractAgent=type("AbstractAgent", (), {"__init__": agent_init, "__module__": "fake_navsim"}))
    module("navsim.planning.training.abstract_feature_target_builder",
           AbstractFeatureBuilder=fake("AbstractFeatureBuilder"), AbstractTargetBuilder=fake("AbstractTargetBuilder"))
    names = ["AgentInput", "Annotations", "Camera", "Cameras", "EgoStatus", "Frame", "Lidar", "PDMResults", "Scene",
             "SceneFilter", "SceneMetadata", "SensorConfig", "Trajectory"]
    module("navsim.common.dataclasses", **{n: fake(n) for n in names})
    module("navsim.common.dataloader", SceneLoader=fake("SceneLoader"))
    enums = {n: fake(n) for n in ["StateSE2Index", "BoundingBoxIndex", "LidarIndex"]}
    if not V1:
        enums["SceneFrameType"] = fake("SceneFrameType")
    module("navsim.common.enums", **enums)
    module("nuplan.planning.simulation.trajectory.trajectory_sampling", TrajectorySampling=fake("TrajectorySampling"))

    import navsim_ext.compat as compat
    report = {"have": compat.HAVE_NAVSIM, "major": compat.NAVSIM_MAJOR,
              "kwargs": sorted(compat.abstract_agent_init_kwargs("S", True)),
              "modules": {n: getattr(compat, n).__module__ for n in compat.__all__ if isinstance(getattr(compat, n), type)}}
    print(json.dumps(report))
    """
)


def _run(code: str, **env) -> dict:
    environment = dict(os.environ, PYTHONPATH=REPO, **env)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environment, cwd=REPO,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_own_branch_without_navsim():
    import importlib.util

    if importlib.util.find_spec("navsim") is not None:
        pytest.skip("a real navsim is installed here")
    import navsim_ext.compat as compat
    from navsim_ext.agents.abstract_agent import AbstractAgent
    from navsim_ext.agents.abstract_builders import AbstractFeatureBuilder, AbstractTargetBuilder
    from navsim_ext.common import dataclasses, enums, loader

    assert compat.HAVE_NAVSIM is False and compat.NAVSIM_MAJOR == 2 and "navsim" in compat.NAVSIM_IMPORT_ERROR
    assert compat.AbstractAgent is AbstractAgent
    assert (compat.AbstractFeatureBuilder, compat.AbstractTargetBuilder) == (AbstractFeatureBuilder, AbstractTargetBuilder)
    assert compat.SceneLoader is loader.SceneLoader and compat.TrajectorySampling is dataclasses.TrajectorySampling
    for name in ("AgentInput", "Scene", "Trajectory", "SensorConfig", "SceneFilter", "PDMResults", "Camera"):
        assert getattr(compat, name) is getattr(dataclasses, name)
    assert compat.LidarIndex is enums.LidarIndex and compat.SceneFrameType is enums.SceneFrameType
    assert compat.abstract_agent_init_kwargs("s", True) == {"trajectory_sampling": "s", "requires_scene": True}


def test_navsim_branch_reexports_navsim_and_nuplan_classes():
    report = _run(FAKE_NAVSIM)
    assert report["have"] is True and report["major"] == 2
    assert report["kwargs"] == ["requires_scene", "trajectory_sampling"]
    own = {name: module for name, module in report["modules"].items() if module != "fake_navsim"}
    assert own == {}, f"not taken from navsim/nuplan: {own}"
    expected = {"AbstractAgent", "AbstractFeatureBuilder", "AbstractTargetBuilder", "SceneLoader", "TrajectorySampling", "AgentInput",
                "Scene", "Trajectory", "SensorConfig", "SceneFilter", "PDMResults", "SceneFrameType", "LidarIndex"}
    assert expected <= set(report["modules"])


def test_navsim_v1_branch():
    report = _run(FAKE_NAVSIM, FAKE_NAVSIM_V1="1")
    assert report["have"] is True and report["major"] == 1 and report["kwargs"] == ["requires_scene"]
    assert report["modules"]["SceneFrameType"] == "navsim_ext.common.enums"  # v1 lacks it: ours fills in


def test_scene_loader_for_maps_navsim_cannot_open(tmp_path):
    """navsim's SceneLoader for a nuPlan map root (or no root), ours for a folder of our vector maps."""
    ours, nuplan_root = tmp_path / "maps", tmp_path / "nuplan_maps"
    ours.mkdir()
    nuplan_root.mkdir()
    (nuplan_root / "nuplan-maps-v1.0.json").write_text("{}")
    code = FAKE_NAVSIM + textwrap.dedent(f"""
        picked = {{root: compat.scene_loader_class(root).__module__ for root in ({str(ours)!r}, {str(nuplan_root)!r})}}
        os.environ.pop("NUPLAN_MAPS_ROOT", None)
        picked["unset"] = compat.scene_loader_class().__module__
        os.environ["NUPLAN_MAPS_ROOT"] = {str(ours)!r}
        picked["env"] = compat.scene_loader_class().__module__
        print(json.dumps(picked))
        """)
    picked = _run(code)
    assert picked == {str(ours): "navsim_ext.common.loader", str(nuplan_root): "fake_navsim", "unset": "fake_navsim",
                      "env": "navsim_ext.common.loader"}


def test_forcing_own_classes():
    report = _run(FAKE_NAVSIM, NAVSIM_EXT_USE_OWN="1")
    assert report["have"] is False and report["modules"]["SceneLoader"] == "navsim_ext.common.loader"


def test_everything_imports_with_navsim_and_nuplan_blocked():
    code = textwrap.dedent(
        """
        import importlib, json, sys

        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("navsim", "nuplan", "pyquaternion"):
                    raise ImportError(f"blocked {name}")
                return None

        sys.meta_path.insert(0, Block())
        modules = ["navsim_ext.compat", "navsim_ext.common", "navsim_ext.common.dataclasses", "navsim_ext.common.loader",
                   "navsim_ext.common.pcd", "navsim_ext.common.enums", "navsim_ext.common.map_api",
                   "navsim_ext.agents", "navsim_ext.agents.abstract_agent", "navsim_ext.agents.abstract_builders"]
        for name in modules:
            importlib.import_module(name)
        import navsim_ext.compat as compat
        leaked = sorted(m for m in sys.modules if m.split(".")[0] in ("navsim", "nuplan", "pyquaternion"))
        print(json.dumps({"have": compat.HAVE_NAVSIM, "leaked": leaked}))
        """
    )
    report = _run(code)
    assert report == {"have": False, "leaked": []}
