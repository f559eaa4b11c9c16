"""Every bad-input case raises an error naming the file or token and what is wrong (issue 2, item 7)."""
from __future__ import annotations

import pickle

import pytest

from _common_helpers import make_openscene_dataset
from navsim_ext.common import DataError, MissingDataError, SceneFilter, SceneLoader, SensorConfig, UnknownTokenError


@pytest.fixture()
def dataset(tmp_path):
    return make_openscene_dataset(tmp_path, num_logs=1, frames_per_log=14)


def _log_path(dataset):
    return dataset["data_path"] / f"{dataset['log_names'][0]}.pkl"


def _rewrite(dataset, edit):
    frames = pickle.loads(_log_path(dataset).read_bytes())
    edit(frames)
    _log_path(dataset).write_bytes(pickle.dumps(frames))
    return frames


def _loader(dataset, sensor_config=None):
    return SceneLoader(dataset["data_path"], dataset["sensor_path"], SceneFilter(),
                       sensor_config=sensor_config or SensorConfig.build_no_sensors())


def test_missing_log_folder(tmp_path):
    with pytest.raises(MissingDataError, match="data_path.*not found") as info:
        SceneLoader(tmp_path / "navsim_logs" / "nope", tmp_path, SceneFilter())
    assert str(tmp_path / "navsim_logs" / "nope") in str(info.value)


@pytest.mark.parametrize("content", [b"this is not a pickle", b"", "truncated"])
def test_corrupt_log_pickle(dataset, content):
    path = _log_path(dataset)
    content = path.read_bytes()[: len(path.read_bytes()) // 2] if content == "truncated" else content
    path.write_bytes(content)
    with pytest.raises(DataError, match="corrupt") as info:
        _loader(dataset)
    assert str(path) in str(info.value)


def test_log_pickle_of_wrong_type(dataset):
    _log_path(dataset).write_bytes(pickle.dumps({"token": "x"}))
    with pytest.raises(DataError, match="expected a list of frame dicts") as info:
        _loader(dataset)
    assert str(_log_path(dataset)) in str(info.value)


def test_frame_entry_not_a_dict(dataset):
    _rewrite(dataset, lambda frames: frames.__setitem__(2, ["not", "a", "dict"]))
    with pytest.raises(DataError, match="index 2 is a list") as info:
        _loader(dataset)
    assert str(_log_path(dataset)) in str(info.value)


@pytest.mark.parametrize("key", ["ego2global_rotation", "roadblock_ids", "cams", "lidar_path", "token"])
def test_frame_missing_key(dataset, key):
    frames = _rewrite(dataset, lambda frames: frames[5].pop(key))
    with pytest.raises(DataError) as info:
        _loader(dataset)
    message = str(info.value)
    assert isinstance(info.value, KeyError)  # NAVSIM raises a bare KeyError here; code catching it keeps working
    assert str(_log_path(dataset)) in message and key in message and "index 5" in message
    if key != "token":
        assert frames[5]["token"] in message


def test_missing_annotations_only_break_the_scene(dataset):
    frames = _rewrite(dataset, lambda frames: frames[9].pop("anns"))
    loader = _loader(dataset)
    loader.get_agent_input_from_token(loader.tokens[0])  # agents never need ground truth
    with pytest.raises(DataError, match="no 'anns'") as info:
        loader.get_scene_from_token(loader.tokens[0])
    assert frames[9]["token"] in str(info.value) and dataset["log_names"][0] in str(info.value)
    assert isinstance(info.value, KeyError)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda f: f.__setitem__("ego2global_rotation", [0.0, 0.0, 0.0, 0.0]), "zero or non-finite norm"),
        (lambda f: f.__setitem__("ego_dynamic_state", [1.0, 2.0]), "ego_dynamic_state"),
        (lambda f: f.__setitem__("driving_command", [0, 1]), "driving_command"),
        (lambda f: f["cams"].pop("CAM_L2"), "CAM_L2"),
    ],
)
def test_malformed_values_name_the_frame(dataset, edit, message):
    frames = _rewrite(dataset, lambda frames: edit(frames[1]))
    loader = _loader(dataset)
    with pytest.raises(DataError, match=message) as info:
        loader.get_agent_input_from_token(loader.tokens[0])
    assert frames[1]["token"] in str(info.value)


@pytest.mark.parametrize("sensor", ["cam_r1", "lidar_pc"])
def test_missing_sensor_file(dataset, sensor):
    frame = dataset["frames"][dataset["log_names"][0]][3]
    relative = frame["lidar_path"] if sensor == "lidar_pc" else frame["cams"]["CAM_R1"]["data_path"]
    (dataset["sensor_path"] / relative).unlink()
    loader = _loader(dataset, SensorConfig(**{n: (n == sensor) for n in SensorConfig.__dataclass_fields__}))
    with pytest.raises(FileNotFoundError) as info:
        loader.get_agent_input_from_token(loader.tokens[0])
    assert isinstance(info.value, MissingDataError)
    assert str(dataset["sensor_path"] / relative) in str(info.value) and frame["token"] in str(info.value)


def test_corrupt_sensor_files(dataset):
    frame = dataset["frames"][dataset["log_names"][0]][3]
    (dataset["sensor_path"] / frame["cams"]["CAM_F0"]["data_path"]).write_bytes(b"not a jpeg")
    (dataset["sensor_path"] / frame["lidar_path"]).write_bytes(b"not a pcd")
    for name, path in (("cam_f0", frame["cams"]["CAM_F0"]["data_path"]), ("lidar_pc", frame["lidar_path"])):
        loader = _loader(dataset, SensorConfig(**{n: (n == name) for n in SensorConfig.__dataclass_fields__}))
        with pytest.raises(DataError) as info:
            loader.get_scene_from_token(loader.tokens[0])
        assert str(dataset["sensor_path"] / path) in str(info.value) and frame["token"] in str(info.value)


def test_token_not_in_split(dataset):
    loader = _loader(dataset)
    not_current = dataset["frames"][dataset["log_names"][0]][0]["token"]
    for token in ("0123456789abcdef", not_current):
        for method in (loader.get_scene_from_token, loader.get_agent_input_from_token):
            with pytest.raises(UnknownTokenError) as info:
                method(token)
            assert isinstance(info.value, KeyError) and isinstance(info.value, DataError)
            assert token in str(info.value) and str(dataset["data_path"]) in str(info.value)
