"""The parts of bench/nuplan_map_crosscheck.py and bench/navsim_install_crosscheck.py that run without navsim or
nuplan-devkit: reading NAVSIM score CSVs, counting agreement, the poses and raster comparison, finding the sources.
(The benches themselves need both checkouts; their results are in bench/results/, see docs/maps.md.)"""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

import navsim_install_crosscheck as install  # noqa: E402
import nuplan_map_crosscheck as maps  # noqa: E402
from navsim_ext.maps.queries import VectorMapAPI  # noqa: E402
from navsim_ext.synthetic.layouts import build_town  # noqa: E402


def _csv(path: Path, rows) -> Path:
    header = ",token,valid," + ",".join(install.SUBSCORES)
    lines = [header] + [f"{i},{t},{v}," + ",".join(str(x) for x in values) for i, (t, v, values) in enumerate(rows)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_read_rows_keeps_valid_tokens_and_agreement_counts_per_column(tmp_path):
    n = len(install.SUBSCORES)
    ours = install.read_rows(_csv(tmp_path / "ours.csv", [
        ("a", True, [1.0] * n), ("b", True, [0.5] * (n - 2) + ["nan", 0.25]), ("c", False, [0.0] * n),
        ("average_all_frames", True, [0.7] * n)]))
    assert sorted(ours) == ["a", "b"] and math.isnan(ours["b"]["two_frame_extended_comfort"])
    theirs = install.read_rows(_csv(tmp_path / "theirs.csv", [
        ("a", True, [1.0] * (n - 1) + [0.9]), ("b", True, [0.5] * (n - 2) + ["nan", 0.25]), ("d", True, [1.0] * n)]))
    result = install.agreement(ours, theirs)
    assert (result["tokens"], result["only_ours"], result["only_navsim"]) == (2, 0, 1)
    assert result["score"] == {"agree": 1, "max_gap": pytest.approx(0.1)}
    assert result["two_frame_extended_comfort"]["agree"] == 2  # NaN on both sides agrees
    assert result["mean_score_ours"] == pytest.approx(0.625) and result["mean_score_navsim"] == pytest.approx(0.575)
    one_sided = install.agreement({"a": dict(ours["b"])}, {"a": dict(ours["a"])})
    assert one_sided["two_frame_extended_comfort"] == {"agree": 0, "max_gap": math.inf}  # NaN against a number


def test_poses_along_lanes_and_identical_rasters_on_one_map():
    town = build_town("synth-town-02")
    poses = maps.poses_along_lanes(town, 6)
    assert poses.shape == (6, 3)
    api = VectorMapAPI(town)
    assert all(api.lanes_containing(p[:2]) for p in poses)  # each pose sits on a lane
    result = maps.compare_rasters(api, api, poses[:2])
    assert len(result) == 6 and all(v["identical"] == v["poses"] == 2 for v in result.values())


def test_sources_are_a_checkout_or_archived_from_a_bare_repository(tmp_path):
    checkout = tmp_path / "checkout"
    (checkout / "nuplan").mkdir(parents=True)
    (checkout / "nuplan" / "__init__.py").write_text("VERSION = 'stand-in'\n")
    assert install.source_folder(checkout, "nuplan", tmp_path / "scratch") == checkout
    git = ["git", "-c", "user.email=t@example.org", "-c", "user.name=t"]
    subprocess.run([*git, "init", "-q", str(checkout)], check=True)
    subprocess.run([*git, "-C", str(checkout), "add", "."], check=True)
    subprocess.run([*git, "-C", str(checkout), "commit", "-qm", "stand-in"], check=True)
    bare = tmp_path / "bare.git"
    subprocess.run(["git", "clone", "-q", "--bare", str(checkout), str(bare)], check=True)
    extracted = install.source_folder(bare, "nuplan", tmp_path / "scratch")
    assert (extracted / "nuplan" / "__init__.py").read_text() == "VERSION = 'stand-in'\n"
    assert install.source_folder(bare, "nuplan", tmp_path / "w") == tmp_path / "w" / "nuplan_src"
    commit = subprocess.run(["git", "--git-dir", str(bare), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    assert install.repository_commit(bare) == commit.strip() and len(commit.strip()) == 40
    assert install.repository_commit(tmp_path / "nowhere") is None
