"""Scene.map_api resolution: NUPLAN_MAPS_ROOT + navsim_ext.maps.load_vector_map, else None with a clear error."""
from __future__ import annotations

import sys
import types

import pytest

from _common_helpers import make_openscene_dataset
from navsim_ext.common import MapUnavailableError, SceneFilter, SceneLoader
from navsim_ext.common.map_api import clear_map_cache, require_map_api, resolve_map_api


@pytest.fixture(scope="module")
def loader(tmp_path_factory):
    dataset = make_openscene_dataset(tmp_path_factory.mktemp("maps"), with_sensors=False, num_logs=1)
    return SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter(frame_interval=2))


@pytest.fixture(autouse=True)
def fresh_cache():
    clear_map_cache()
    yield
    clear_map_cache()


def _fake_maps_module(monkeypatch, load):
    module = types.ModuleType("navsim_ext.maps")
    module.load_vector_map = load
    monkeypatch.setitem(sys.modules, "navsim_ext.maps", module)


def test_no_root_gives_none_and_a_clear_error(loader, monkeypatch):
    monkeypatch.delenv("NUPLAN_MAPS_ROOT", raising=False)
    scene = loader.get_scene_from_token(loader.tokens[0])
    assert scene.map_api is None
    with pytest.raises(MapUnavailableError) as info:
        require_map_api(scene)
    message = str(info.value)
    assert "NUPLAN_MAPS_ROOT" in message and loader.tokens[0] in message and "us-nv-las-vegas-strip" in message


def test_vector_map_is_loaded_once_per_name(loader, monkeypatch, tmp_path):
    calls = []
    sentinel = object()
    _fake_maps_module(monkeypatch, lambda root, name: calls.append((root, name)) or sentinel)
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(tmp_path))
    scenes = [loader.get_scene_from_token(token) for token in loader.tokens[:3]]
    assert len(scenes) == 3 and all(scene.map_api is sentinel for scene in scenes)
    assert require_map_api(scenes[0]) is sentinel
    assert calls == [(str(tmp_path), "us-nv-las-vegas-strip")]


def test_missing_map_file_gives_none(monkeypatch, tmp_path):
    def missing(root, name):
        raise FileNotFoundError(f"{root}/{name}.json")

    _fake_maps_module(monkeypatch, missing)
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(tmp_path))
    assert resolve_map_api("town-x") is None


def test_broken_map_file_is_not_hidden(monkeypatch, tmp_path):
    def broken(root, name):
        raise ValueError("corrupt map")

    _fake_maps_module(monkeypatch, broken)
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(tmp_path))
    with pytest.raises(ValueError, match="corrupt map"):
        resolve_map_api("town-y")


def test_real_vector_map_module_missing_file(monkeypatch, tmp_path):
    pytest.importorskip("navsim_ext.maps")
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(tmp_path))
    assert resolve_map_api("no-such-town") is None


def test_nuplan_maps_are_used_for_nuplan_locations_when_nuplan_imports(monkeypatch, tmp_path):
    calls = []
    for name in ("nuplan", "nuplan.common", "nuplan.common.maps", "nuplan.common.maps.nuplan_map"):
        monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    factory = types.ModuleType("nuplan.common.maps.nuplan_map.map_factory")
    factory.get_maps_api = lambda root, version, name: calls.append((root, version, name)) or "nuplan-map"
    monkeypatch.setitem(sys.modules, "nuplan.common.maps.nuplan_map.map_factory", factory)
    _fake_maps_module(monkeypatch, lambda root, name: "vector-map")
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(tmp_path))
    assert resolve_map_api("us-ma-boston") == "vector-map"  # no nuplan-maps-v1.0.json: our vector map
    clear_map_cache()
    (tmp_path / "nuplan-maps-v1.0").mkdir()  # a folder of that name is not nuPlan's layout (sessions <= 34 said so)
    assert resolve_map_api("us-ma-boston") == "vector-map"
    clear_map_cache()
    (tmp_path / "nuplan-maps-v1.0.json").write_text("{}")  # download_maps: <root>/nuplan-maps-v1.0.json
    assert resolve_map_api("us-ma-boston") == "nuplan-map"
    assert resolve_map_api("synthetic-town") == "vector-map"  # not a nuPlan location
    assert calls == [(str(tmp_path), "nuplan-maps-v1.0", "us-ma-boston")]
