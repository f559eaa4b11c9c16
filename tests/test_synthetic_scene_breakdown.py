"""Scores by scenario label: join of metadata/scenes.csv and an evaluation folder's per-token CSV."""
from __future__ import annotations

import math

import pytest

from navsim_ext.synthetic.scene_breakdown import (SCENE_LABELS, label_table, read_log_kinds, read_scene_kinds,
                                                  read_scene_labels, read_token_scores, scores_by_label)

HEADER = ",token,valid,no_at_fault_collisions,drivable_area_compliance,history_comfort,score\n"


def write_world(root, flags):
    (root / "metadata").mkdir(parents=True)
    lines = ["token,split," + ",".join(SCENE_LABELS)]
    for token, set_labels in flags.items():
        lines.append(f"{token},test," + ",".join("True" if name in set_labels else "False" for name in SCENE_LABELS))
    (root / "metadata" / "scenes.csv").write_text("\n".join(lines) + "\n")


def write_scores(folder, rows, stamp="2026.01.01.00.00.00"):
    folder.mkdir(parents=True, exist_ok=True)
    body = "".join(f"{i},{t},{v},{nc},{dac},{hc},{s}\n" for i, (t, v, nc, dac, hc, s) in enumerate(rows))
    (folder / f"{stamp}.csv").write_text(HEADER + body + f"{len(rows)},average_all_frames,True,1,1,1,0.5\n")


def test_means_per_label_all_and_none(tmp_path):
    write_world(tmp_path / "world", {"a": {"red_light_ahead"}, "b": {"red_light_ahead", "turn_left"}, "c": set(),
                                     "d": {"turn_left"}})
    write_scores(tmp_path / "x", [("a", True, 0, 1, 1, 0.0), ("b", True, 1, 1, 0, 0.5), ("c", True, 1, 1, 1, 1.0),
                                  ("d", False, 1, 1, 1, 1.0)])  # d is invalid: left out
    write_scores(tmp_path / "y", [("a", True, 1, 1, 1, 1.0), ("b", True, 1, 0, 1, 0.0), ("c", True, 1, 1, 1, 0.25)])
    labels = read_scene_labels(tmp_path / "world")
    scores = {"x": read_token_scores(tmp_path / "x"), "y": read_token_scores(tmp_path / "y")}
    assert set(scores["x"]) == {"a", "b", "c"}  # summary row and invalid token skipped
    out = scores_by_label(labels, scores)
    assert out["all"]["scenes"] == 3 and out["all"]["score"] == {"x": 50.0, "y": round(100 * 1.25 / 3, 2)}
    assert out["red_light_ahead"]["scenes"] == 2 and out["red_light_ahead"]["score"] == {"x": 25.0, "y": 50.0}
    assert out["red_light_ahead"]["no_at_fault_collisions"]["x"] == 50.0
    assert out["turn_left"]["scenes"] == 1 and out["turn_left"]["drivable_area_compliance"]["y"] == 0.0
    assert out["none"]["scenes"] == 1 and out["none"]["score"]["y"] == 25.0
    assert out["blocked_lane"]["scenes"] == 0 and math.isnan(out["blocked_lane"]["score"]["x"])
    table = label_table(out)
    assert "| red_light_ahead | 2 | 25.0 | 50.0 |" in table and "| blocked_lane | 0 | - | - |" in table


def test_bad_inputs_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="scenes.csv"):
        read_scene_labels(tmp_path)
    (tmp_path / "metadata").mkdir()
    (tmp_path / "metadata" / "scenes.csv").write_text("token,turn_left\nabc,True\n")
    with pytest.raises(ValueError, match="lacks column"):
        read_scene_labels(tmp_path)
    (tmp_path / "metadata" / "scenes.csv").write_text("token," + ",".join(SCENE_LABELS) + "\nabc," +
                                                      ",".join(["maybe"] * len(SCENE_LABELS)) + "\n")
    with pytest.raises(ValueError, match="line 2"):
        read_scene_labels(tmp_path)
    with pytest.raises(FileNotFoundError, match="empty not found"):
        read_token_scores(tmp_path / "empty")
    write_scores(tmp_path / "s", [("zzz", True, 1, 1, 1, 1.0)])
    with pytest.raises(ValueError, match="no scene labels"):
        scores_by_label({"abc": {"turn_left": True}}, {"x": read_token_scores(tmp_path / "s")})


def test_categorical_kinds_and_the_gap_each_group_accounts_for(tmp_path):
    (tmp_path / "world" / "metadata").mkdir(parents=True)
    (tmp_path / "world" / "metadata" / "scenes.csv").write_text(
        "token,site,ego_maneuver\na,curve,\nb,curve,lane_change_left\nc,straight,\nd,straight,nudge\n")
    kinds = read_scene_kinds(tmp_path / "world")
    assert kinds["a"] == {"ego_maneuver=lane_change_left": False, "ego_maneuver=nudge": False,
                          "ego_maneuver=none": True, "site=curve": True, "site=straight": False}
    write_scores(tmp_path / "agent", [("a", True, 1, 1, 1, 0.5), ("b", True, 1, 0, 1, 0.0), ("c", True, 1, 1, 1, 1.0),
                                      ("d", True, 1, 1, 1, 0.75)])
    write_scores(tmp_path / "human", [("a", True, 1, 1, 1, 1.0), ("b", True, 1, 1, 1, 1.0), ("c", True, 1, 1, 1, 1.0),
                                      ("d", True, 1, 1, 1, 0.5)])
    scores = {name: read_token_scores(tmp_path / name) for name in ("agent", "human")}
    out = scores_by_label(kinds, scores, reference="human", with_none=False)
    assert "none" not in out and out["site=curve"]["scenes"] == 2
    assert out["all"]["gap_points"] == {"agent": 31.25, "human": 0.0}  # (0.5 + 1 + 0 - 0.25) / 4
    assert out["site=curve"]["gap_points"]["agent"] == 37.5 and out["site=straight"]["gap_points"]["agent"] == -6.25
    parts = [out[k]["gap_points"]["agent"] for k in out if k.startswith("site=")]
    assert math.isclose(sum(parts), out["all"]["gap_points"]["agent"])  # the groups of one column split the gap
    assert "| ego_maneuver=lane_change_left | 1 | 25.0 | 0.0 |" in label_table(out, "gap_points")
    with pytest.raises(ValueError, match="reference 'expert'"):
        scores_by_label(kinds, scores, reference="expert")
    with pytest.raises(ValueError, match="lacks column"):
        read_scene_kinds(tmp_path / "world", columns=("site", "weather"))


def test_log_kinds_group_logs_and_refuse_a_log_that_disagrees(tmp_path):
    (tmp_path / "metadata").mkdir()
    csv_path = tmp_path / "metadata" / "scenes.csv"
    csv_path.write_text("token,log_name,site,ego_maneuver\na,log1,curve,\nb,log1,curve,nudge\nc,log2,,\n")
    assert read_log_kinds(tmp_path) == {"log1": "curve", "log2": "none"}
    with pytest.raises(ValueError, match="log log1 has ego_maneuver 'nudge' and 'none'"):
        read_log_kinds(tmp_path, "ego_maneuver")  # its two scenes disagree
    csv_path.write_text("token,log_name,site\na,log1,curve\nb,log1,straight\n")
    with pytest.raises(ValueError, match="line 3: log log1 has site 'straight' and 'curve'"):
        read_log_kinds(tmp_path)
    with pytest.raises(ValueError, match="lacks column"):
        read_log_kinds(tmp_path, "weather")
