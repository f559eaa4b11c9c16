"""Anchor clustering (k-means per command group), its file format, CLI, and the visualisation CLI."""
from __future__ import annotations

import gzip
import json
import pickle

import numpy as np
import pytest
import torch

from _pie_agent_helpers import synthetic_world
from pie_agent.anchor_clustering import cluster_anchor_sets, kmeans, save_anchor_sets, trajectories_from_cache
from pie_agent.cli import cluster_anchors, visualize
from pie_agent.model.anchors import load_anchor_sets


def _straight_lines(speeds, lateral_per_pose=0.0, num_poses=8):
    t = 0.5 * np.arange(1, num_poses + 1)
    return np.stack([np.stack([v * t, lateral_per_pose * np.arange(1, num_poses + 1)], -1) for v in speeds])


def test_kmeans_recovers_well_separated_centres_and_is_deterministic():
    rng = np.random.default_rng(5)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    points = np.concatenate([c + 0.1 * rng.standard_normal((50, 2)) for c in centres])
    found = kmeans(points, 3, seed=1)
    for centre in centres:
        assert np.min(np.linalg.norm(found - centre, axis=1)) < 0.1
    np.testing.assert_array_equal(found, kmeans(points, 3, seed=1))
    with pytest.raises(ValueError, match="fewer than k=3"):
        kmeans(points[:2], 3)


def test_cluster_anchor_sets_per_command_group_and_file_round_trip(tmp_path):
    left = _straight_lines(np.linspace(2, 10, 30), lateral_per_pose=0.8)
    straight = _straight_lines(np.linspace(2, 15, 40))
    right = _straight_lines(np.linspace(2, 10, 25), lateral_per_pose=-0.8)
    trajectories = np.concatenate([left, straight, right])
    labels = np.array([0] * 30 + [1] * 40 + [2] * 25)
    sets = cluster_anchor_sets(trajectories, labels, k=5, seed=0)
    assert sets["counts"].tolist() == [30, 40, 25, 95]
    for name in ("left", "straight", "right", "all"):
        assert sets[name].shape == (5, 8, 2) and sets[name].dtype == np.float32
    assert np.all(sets["left"][:, -1, 1] > 5) and np.all(sets["right"][:, -1, 1] < -5)
    assert np.allclose(sets["straight"][:, :, 1], 0)
    path = save_anchor_sets(sets, str(tmp_path / "anchors.npz"))
    loaded = load_anchor_sets(path, selection=True, num_anchors=5)
    np.testing.assert_allclose(loaded, np.stack([sets["left"], sets["straight"], sets["right"]]))
    np.testing.assert_allclose(load_anchor_sets(path, selection=False, num_anchors=5)[0], sets["all"])


def test_small_group_is_named_or_filled_from_all_centres():
    trajectories = np.concatenate([_straight_lines(np.linspace(2, 15, 30)), _straight_lines([4, 5], 0.8)])
    labels = np.array([1] * 30 + [0, 0])
    with pytest.raises(ValueError, match="'left' has 2 trajectories, fewer than k=4"):
        cluster_anchor_sets(trajectories, labels, k=4)
    filled = cluster_anchor_sets(trajectories, labels, k=4, fill_small_groups=True)
    np.testing.assert_allclose(filled["left"][:2], trajectories[30:].astype(np.float32))
    assert filled["right"].shape == (4, 8, 2) and filled["counts"].tolist() == [2, 30, 0, 32]


def test_trajectories_from_cache(tmp_path):
    for index, label in enumerate([0, 1, 2, -1]):
        folder = tmp_path / "log" / f"token{index}"
        folder.mkdir(parents=True)
        data = {"trajectory": torch.full((8, 3), float(index)), "action_label": torch.tensor(label)}
        with gzip.open(folder / "pie_target_x.gz", "wb") as handle:
            pickle.dump(data, handle)
    trajectories, labels = trajectories_from_cache(str(tmp_path))
    assert trajectories.shape == (4, 8, 2) and labels.tolist() == [0, 1, 2, -1]
    with pytest.raises(FileNotFoundError, match="pie_target"):
        trajectories_from_cache(str(tmp_path / "empty"))


def test_cluster_cli_on_generated_logs_writes_npz_and_png(tmp_path, capsys):
    world = synthetic_world()
    out = tmp_path / "anchors.npz"
    assert cluster_anchors.main(["--data-path", str(world / "navsim_logs" / "synthetic"), "--out", str(out),
                                 "--k", "2", "--fill-small-groups", "--no-progress"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert sum(report["trajectories_per_group"][g] for g in ("left", "straight", "right")) <= \
        report["trajectories_per_group"]["all"]
    assert load_anchor_sets(str(out), selection=True, num_anchors=2).shape == (3, 2, 8, 2)
    assert (tmp_path / "anchors.png").stat().st_size > 5_000


def test_visualize_cli_writes_png_per_token(tmp_path, capsys, monkeypatch):
    world = synthetic_world()
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(world / "maps"))  # restored after the CLI sets it
    args = ["--data-path", str(world / "navsim_logs" / "synthetic"), "--sensor-path",
            str(world / "sensor_blobs" / "synthetic"), "--maps-root", str(world / "maps"), "--preset", "tiny",
            "--num-tokens", "1", "--out-dir", str(tmp_path / "pictures")]
    assert visualize.main(args) == 0
    pictures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["pictures"]
    assert len(pictures) == 1 and pictures[0].endswith(".png")
    with open(pictures[0], "rb") as handle:
        assert handle.read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="not scenes"):
        visualize.main(args[:-4] + ["--token", "ffffffffffffffff", "--out-dir", str(tmp_path)])


def test_visualize_cli_draws_the_collision_veto(tmp_path, capsys, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pie_agent.plotting import _draw_trajectories

    candidates = np.stack([np.stack([np.arange(1, 9) * 2.0, np.full(8, y), np.zeros(8)], axis=1) for y in (0, 2, 4)])
    fig, ax = plt.subplots()
    _draw_trajectories(ax, {"trajectory_candidates": candidates, "trajectory_scores": np.zeros(3),
                            "trajectory_vetoed": np.array([1.0, 0.0, 1.0])}, None)
    dashed = [line for line in ax.get_lines() if line.get_linestyle() == "--"]
    assert len(dashed) == 2 and dashed[0].get_label().startswith("vetoed")
    plt.close(fig)
    world = synthetic_world()
    monkeypatch.setenv("NUPLAN_MAPS_ROOT", str(world / "maps"))
    args = ["--data-path", str(world / "navsim_logs" / "synthetic"), "--sensor-path",
            str(world / "sensor_blobs" / "synthetic"), "--maps-root", str(world / "maps"), "--num-tokens", "1",
            "--out-dir", str(tmp_path / "pictures"), "--collision-veto"]
    with pytest.raises(ValueError, match="collision_veto"):  # the tiny preset has no dense head to read boxes from
        visualize.main(args + ["--preset", "tiny"])
    config = tmp_path / "dense.yaml"
    config.write_text("preset: tiny\ndense_agent_head: true\n")
    assert visualize.main(args + ["--config", str(config)]) == 0
    pictures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["pictures"]
    assert len(pictures) == 1 and (tmp_path / "pictures").is_dir()
