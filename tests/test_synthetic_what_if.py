"""navsim_ext.synthetic.what_if and GeneratorConfig.lead_braking: twins of a world's logs that share every history
frame and differ only in whether the lead vehicle brakes afterwards."""
from __future__ import annotations

import pickle
import shutil

import numpy as np
import pytest

from navsim_ext.synthetic.generator import GeneratorConfig, generate, world_map
from navsim_ext.synthetic.scenario import plan_log
from navsim_ext.synthetic.what_if import check_same_history, log_index, world_config, write_twin_world

LOGS, SEED = 10, 5


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("what_if") / "world"
    rows = generate(GeneratorConfig(out_dir=str(root), num_scenes=LOGS, seed=SEED, cameras=False, lidar=False),
                    workers=1, progress=False)
    assert any(r["lead_vehicle"] for r in rows) and not all(r["lead_vehicle"] for r in rows), \
        "the fixture needs logs with and without a lead vehicle"
    return root, rows


def _frames(root, log_name):
    with open(root / "navsim_logs" / "synthetic" / f"{log_name}.pkl", "rb") as handle:
        return pickle.load(handle)


def test_a_flipped_twin_keeps_the_history_and_flips_only_the_lead_brake(world, tmp_path):
    root, rows = world
    twin_rows = write_twin_world(root, tmp_path / "twin", [r["log_name"] for r in rows], progress=False)
    twin = {r["token"]: r for r in twin_rows}
    assert sorted(twin) == sorted(r["token"] for r in rows)  # same tokens, same log names
    for row in rows:
        other = twin[row["token"]]
        assert other["lead_vehicle"] == row["lead_vehicle"]
        a, b = _frames(root, row["log_name"]), _frames(tmp_path / "twin", row["log_name"])
        for k in range(4):  # the history frames: what the planner sees, identical
            assert np.array_equal(a[k]["anns"]["gt_boxes"], b[k]["anns"]["gt_boxes"])
            assert np.array_equal(a[k]["ego2global_translation"], b[k]["ego2global_translation"])
        if row["lead_vehicle"]:
            assert other["lead_brake_planned"] != row["lead_brake_planned"]
            # the lead's future differs, so the ego (the human replay reacts) or a box differs after the history
            assert any(not np.array_equal(fa["anns"]["gt_boxes"], fb["anns"]["gt_boxes"])
                       for fa, fb in zip(a[4:], b[4:]))
        else:
            assert not other["lead_brake_planned"] and not row["lead_brake_planned"]
            assert (root / "navsim_logs" / "synthetic" / f"{row['log_name']}.pkl").read_bytes() == \
                (tmp_path / "twin" / "navsim_logs" / "synthetic" / f"{row['log_name']}.pkl").read_bytes()
    assert (tmp_path / "twin" / "maps").is_dir() and not (tmp_path / "twin" / "sensor_blobs").exists()
    assert world_config(tmp_path / "twin").seed == SEED  # the twin's metadata: a world of its own
    assert "lead_brake_planned" in (tmp_path / "twin" / "metadata" / "scenes.csv").read_text().splitlines()[0]


@pytest.mark.parametrize("mode, brakes", [("never", False), ("always", True)])
def test_never_and_always_override_every_lead(world, tmp_path, mode, brakes):
    root, rows = world
    twin = write_twin_world(root, tmp_path / mode, [r["log_name"] for r in rows], lead_braking=mode, progress=False)
    leads = [r for r in twin if r["lead_vehicle"]]
    assert leads and all(r["lead_brake_planned"] == brakes for r in leads)


def test_as_drawn_writes_the_same_logs(world, tmp_path):
    root, rows = world
    write_twin_world(root, tmp_path / "same", [r["log_name"] for r in rows], lead_braking="as_drawn", progress=False)
    for row in rows:
        assert (root / "navsim_logs" / "synthetic" / f"{row['log_name']}.pkl").read_bytes() == \
            (tmp_path / "same" / "navsim_logs" / "synthetic" / f"{row['log_name']}.pkl").read_bytes()


def test_a_changed_history_frame_is_named(world, tmp_path):
    root, rows = world
    name = rows[0]["log_name"]
    original = root / "navsim_logs" / "synthetic" / f"{name}.pkl"
    changed = tmp_path / f"{name}.pkl"
    frames = _frames(root, name)
    frames[2]["anns"]["gt_boxes"] = frames[2]["anns"]["gt_boxes"] + 0.1
    changed.write_bytes(pickle.dumps(frames))
    check_same_history(original, original, 1)  # identical: no error
    with pytest.raises(ValueError, match=f"{name}: history frame 2"):
        check_same_history(original, changed, 1)


def test_bad_settings_and_inputs_are_named(world, tmp_path):
    root, rows = world
    with pytest.raises(ValueError, match="lead_braking"):
        GeneratorConfig(out_dir=str(tmp_path), num_scenes=1, lead_braking="sometimes")
    with pytest.raises(ValueError, match="lead_braking"):
        plan_log(world_map("synth-town-01"), np.random.default_rng(0), 9.0, 3.5, lead_braking="sometimes")
    with pytest.raises(ValueError, match="what_if_rng"):  # some seed draws a lead that was not to brake
        for seed in range(60):
            plan_log(world_map("synth-town-01"), np.random.default_rng(seed), 9.0, 3.5, lead_braking="always")
    assert log_index(rows[3]["log_name"], SEED) == int(rows[3]["log_name"][-5:])
    with pytest.raises(ValueError, match="seed 6"):
        log_index(rows[3]["log_name"], 6)
    with pytest.raises(ValueError, match="not a log"):
        log_index("2021.07.16.01.46.55_nuplan-log", SEED)
    with pytest.raises(FileNotFoundError, match="missing_log"):
        write_twin_world(root, tmp_path / "twin", ["missing_log_0005-00099"], progress=False)
    several = tmp_path / "several"
    generate(GeneratorConfig(out_dir=str(several), num_scenes=2, seed=SEED, cameras=False, lidar=False,
                             scenes_per_log=2), workers=1, progress=False)
    with pytest.raises(ValueError, match="2 scenes per log"):
        write_twin_world(several, tmp_path / "twin2", [rows[0]["log_name"]], progress=False)
    bare = tmp_path / "bare"
    shutil.copytree(root / "navsim_logs", bare / "navsim_logs")
    with pytest.raises(FileNotFoundError, match="summary.json"):
        world_config(bare)
    assert world_config(root).seed == SEED
