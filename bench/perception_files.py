"""PIE's stored perception for the self-scoring benches: one seeded pass over a scored set's scenes keeps every
head's boxes, logits and velocities as ``<work>/runs/candidates_<label>[_train]/perception<tag>.npz``; the tag names
another dense decode or LiDAR-measured velocities (:func:`decode_tag`), and :func:`perception_arguments` the options
every reader takes to choose the file (bench/self_scoring.py writes them; velocity_error, clearance_threshold_probe,
collision_veto, costly_misses and detection_visibility read them)."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

HEADS = {"dense": "dense_", "query": ""}  # --boxes -> prediction key prefix
KEYS = ("agent_states", "agent_labels", "agent_velocities")


def _agent(work: Path, label: str, checkpoint: str, preset: str, decode_radius: Optional[float] = None,
           lidar_search: Optional[float] = None, refine: int = 0):
    from pie_agent.agent import PIEAgent, stored_config

    config = stored_config(checkpoint) or {"preset": preset}
    config.update(anchor_path=str(work / "runs" / "anchors.npz"), inference_start_timestep=int(label.lstrip("t")))
    if decode_radius is not None:  # the dense head's decode only: same weights, same candidates
        config["dense_decode_radius_m"] = decode_radius
    if lidar_search is not None:  # the dense boxes' velocities measured from the LiDAR: the same boxes and candidates
        config["dense_velocity_lidar_search_m"] = lidar_search
    if refine:
        config["dense_velocity_lidar_refine_frames_back"] = refine
    agent = PIEAgent(config=config, checkpoint_path=checkpoint)
    agent.initialize()
    return agent


def _seeded_pass(agent, work: Path, split: str, tokens: List[str]):
    """The candidate step's own pass over ``tokens`` (test: a scene loader; train: the feature cache, in batches),
    keeping every head's boxes, logits and velocities."""
    from hydra.utils import instantiate

    from navsim_ext.compat import SceneLoader
    from navsim_ext.training.dataset import CacheOnlyDataset
    from pie_agent.candidate_selection import collect_candidates, collect_from_cache
    from pie_agent.cli.fit_candidate_scorer import _TokenSubset
    from pie_agent.pipeline import TRAINED, split_filter

    keep = [prefix + key for prefix in HEADS.values() for key in KEYS
            if prefix != "dense_" or agent.config.dense_agent_head]
    if split == "train":
        cache = CacheOnlyDataset(work / "runs" / f"cache_{TRAINED['pie']}", agent.get_feature_builders(), [],
                                 show_progress=False)
        return collect_from_cache(agent.model, _TokenSubset(cache, tokens), seed=0, keep=keep)
    world = work / "world"
    loader = SceneLoader(world / "navsim_logs" / "synthetic", world / "sensor_blobs" / "synthetic",
                         instantiate(split_filter(world, "test")), sensor_config=agent.get_sensor_config())
    return collect_candidates(agent, loader, tokens, seed=0, keep=keep)


def decode_tag(decode_radius: Optional[float], lidar_search: Optional[float] = None, refine: int = 0) -> str:
    """The file-name suffix of perception made with another dense decode and / or LiDAR-measured velocities
    (``""``: the checkpoint's own)."""
    return ("" if decode_radius is None else f"_r{decode_radius:g}") + \
        ("" if lidar_search is None else f"_lv{lidar_search:g}") + (f"_f{refine}" if refine else "")


TAG_OPTIONS = {"r": "--dense-decode-radius", "lv": "--lidar-velocity-search", "f": "--lidar-velocity-refine"}


def tag_options(tag: str) -> str:
    """The command-line options that make the perception file of a :func:`decode_tag` (``"_r2.5_lv5"`` ->
    ``" --dense-decode-radius 2.5 --lidar-velocity-search 5"``), for the hint of a missing-file error."""
    import re

    return "".join(f" {TAG_OPTIONS[key]} {value}" for key, value in re.findall(r"_(lv|r|f)([^_]+)", tag))


def same_box_velocities(path: Path, base: Dict[str, np.ndarray]) -> np.ndarray:
    """The ``dense_agent_velocities`` of the perception file ``path``, another velocity source for ``base``'s boxes:
    its tokens, dense boxes and logits must be ``base``'s (else SystemExit naming the file)."""
    with np.load(path) as other:
        if [str(t) for t in other["tokens"]] != [str(t) for t in base["tokens"]] or any(
                not np.array_equal(other[key], base[key]) for key in ("dense_agent_states", "dense_agent_labels")):
            raise SystemExit(f"{path}: not the boxes of the others (other tokens, boxes or logits): only the "
                             "velocities may differ")
        return other["dense_agent_velocities"]


def perception_arguments(parser: argparse.ArgumentParser, threshold: bool = True, refine: bool = True) -> None:
    """The options naming which of this script's perception files a reader uses: ``--threshold`` (the boxes PIE
    believes in), ``--lidar-velocity-search`` and ``--lidar-velocity-refine`` (their LiDAR-measured velocities);
    checked by :func:`check_perception_arguments`."""
    if threshold:
        parser.add_argument("--threshold", type=float, default=0.5, help="sigmoid(logit) of a box PIE believes in")
    parser.add_argument("--lidar-velocity-search", type=float, default=None, metavar="M",
                        help="the dense boxes' velocities measured from the two LiDAR sweeps, searched within M m of "
                        "the network's (PIEConfig.dense_velocity_lidar_search_m; files perception_lvM.npz)")
    if refine:
        parser.add_argument("--lidar-velocity-refine", type=int, default=0, metavar="N",
                            help="with --lidar-velocity-search: refined on the LiDAR N frames back "
                            "(PIEConfig.dense_velocity_lidar_refine_frames_back; files perception_lvM_fN.npz)")


def check_perception_arguments(args: argparse.Namespace) -> None:
    """SystemExit naming the option of :func:`perception_arguments` that is out of range."""
    threshold = getattr(args, "threshold", 0.5)
    if not 0.0 < threshold < 1.0:
        raise SystemExit(f"--threshold {threshold} must be in (0, 1)")
    search, refine = args.lidar_velocity_search, getattr(args, "lidar_velocity_refine", 0)
    if search is not None and not 0.0 < search < float("inf"):
        raise SystemExit(f"--lidar-velocity-search {search} must be a finite distance > 0 (m)")
    if refine and (search is None or refine < 0):
        raise SystemExit(f"--lidar-velocity-refine {refine} must be > 0 and needs --lidar-velocity-search")


def perception(work: Path, label: str, checkpoint: str, preset: str, scored: Dict[str, np.ndarray],
               split: str = "test", decode_radius: Optional[float] = None,
               lidar_search: Optional[float] = None, refine: int = 0) -> Dict:
    """PIE's box / label / velocity predictions of every head it has, for the tokens of the ``split``'s scored set
    in order: read from ``<its folder>/perception<tag>.npz`` or made by one seeded pass that must reproduce
    ``scored['candidates']`` (else SystemExit); ``decode_radius``: the dense head decoded with that
    ``PIEConfig.dense_decode_radius_m`` instead of the checkpoint's, ``lidar_search``: with that
    ``PIEConfig.dense_velocity_lidar_search_m`` and ``refine`` its refinement frame (:func:`decode_tag` names its
    file)."""
    folder = work / "runs" / (f"candidates_{label}" + ("_train" if split == "train" else ""))
    path = folder / f"perception{decode_tag(decode_radius, lidar_search, refine)}.npz"
    tokens = [str(t) for t in scored["tokens"]]
    if path.is_file():
        with np.load(path) as saved:
            if [str(t) for t in saved["tokens"]] == tokens:
                return {key: saved[key] for key in saved.files if key != "tokens"}
        raise SystemExit(f"{path}: its tokens are not those of the scored {split} set (delete it to recompute)")
    found = _seeded_pass(_agent(work, label, checkpoint, preset, decode_radius, lidar_search, refine), work, split,
                         tokens)
    if not np.allclose(found.candidates, scored["candidates"], atol=1e-4):
        raise SystemExit(f"{checkpoint}: the candidates of a seeded pass differ from the scored {split} set in "
                         f"{folder}: not the checkpoint (or inference) that folder was scored with")
    np.savez(path, tokens=np.asarray(tokens), **found.kept)
    return found.kept


def detections(kept: Dict[str, np.ndarray], i: int, prefix: str, threshold: float):
    """Scene ``i``'s confident boxes (M, 5) and velocities (M, 2), ego frame."""
    logits = kept[f"{prefix}agent_labels"][i]
    keep = 1.0 / (1.0 + np.exp(-logits)) >= threshold
    return kept[f"{prefix}agent_states"][i][keep], kept[f"{prefix}agent_velocities"][i][keep]
