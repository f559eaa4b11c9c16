"""Does the learned re-ranker gain from the dense head's less certain boxes? On a learning-bench work folder that
bench/self_scoring.py has read (it keeps PIE's boxes of the scored training and test scenes as ``perception.npz``),
the re-ranker's agent-clearance columns - :data:`CLEARANCE_COLUMNS`, from
:func:`pie_agent.agent_clearance.agent_clearance` at the fixed box threshold 0.5 - are recomputed with the boxes of
sigmoid >= each ``--thresholds`` value, the re-ranker refitted (``--fit-seeds`` seeds) and its test pick scored by
the candidates' real EPDMS. The tracked-path clearance columns (simulated paths) keep threshold 0.5.

bench/costly_misses.py found the vehicles whose miss costs a collision mostly *seen*, at probability 0.25-0.5; at
threshold 0.3 self-scoring's world of the found vehicles nearly equals the world of every vehicle. This asks whether
the map-free re-ranker can use those boxes the same way. The 0.5 row recomputes the stored columns (checked to
1e-4) and must reproduce the bench's own fits.

``--lidar-velocity-search M`` moves the same boxes at the velocities measured from the two LiDAR sweeps
(``perception_lvM.npz``, from ``bench/self_scoring.py --lidar-velocity-search M``, :mod:`pie_agent.lidar_box_velocity`)
instead of the network's; its boxes must be those of ``perception.npz``, whose velocities make the 0.5 check.

    python bench/clearance_threshold_probe.py --work /work/learn29 --out bench/results/clearance_threshold_probe.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DT = 0.5  # s between the candidates' poses
POSES = 8


def clearance_column_indices() -> List[int]:
    """Indices of the columns :func:`clearance_columns` makes, in :data:`pie_agent.candidate_scorer.FEATURE_NAMES`."""
    from pie_agent.candidate_scorer import FEATURE_NAMES

    names = ["min_clearance", "overlap_steps"] + [f"clearance_{i}" for i in range(POSES)]
    return [FEATURE_NAMES.index(name) for name in names]


def clearance_columns(candidates: np.ndarray, boxes: Dict[str, np.ndarray], threshold: float,
                      batch: int = 64) -> np.ndarray:
    """(N, K, P, 3) candidates and the dense head's ``dense_agent_states`` (N, M, 5), ``dense_agent_labels`` (N, M)
    logits, ``dense_agent_velocities`` (N, M, 2) -> (N, K, 2 + P): the re-ranker's minimum clearance, overlap share
    and per-pose clearance columns, scaled as :func:`pie_agent.candidate_scorer.candidate_features` scales them,
    counting the boxes of sigmoid >= ``threshold`` (:func:`pie_agent.agent_clearance.clearance_columns`)."""
    import torch

    from pie_agent.agent_clearance import agent_clearance, clearance_columns as scaled

    keys = ("dense_agent_states", "dense_agent_labels", "dense_agent_velocities")
    out = []
    for start in range(0, len(candidates), batch):
        pred = {key: torch.as_tensor(boxes[key][start:start + batch]).float() for key in keys}
        lowest, overlap, per_pose = scaled(
            agent_clearance(torch.as_tensor(candidates[start:start + batch]).float(), pred, threshold, DT))
        out.append(torch.cat([torch.stack([lowest, overlap], dim=-1), per_pose], dim=-1).numpy())
    return np.concatenate(out)


DENSE_KEYS = ("dense_agent_states", "dense_agent_labels", "dense_agent_velocities")


def _scored(work: Path, label: str, split: str, tag: str = "") -> Dict[str, np.ndarray]:
    """A scored set of the folder with its kept perception, restricted to the scenes the perception covers;
    ``tag`` (:func:`bench.perception_files.decode_tag` of LiDAR-measured velocities): the velocities of
    ``perception<tag>.npz`` for the same boxes, the network's kept as ``network_velocities``."""
    folder = work / "runs" / (f"candidates_{label}" + ("_train" if split == "train" else ""))
    name = "training_set.npz" if split == "train" else "test_set.npz"
    for path in (folder / name, folder / "perception.npz", folder / f"perception{tag}.npz"):
        if not path.is_file():
            from bench.perception_files import tag_options

            raise SystemExit(f"{path} is missing: run bench/learning.py --candidate-oracle and bench/self_scoring.py "
                             f"--fit-seeds 1{tag_options(tag)} on {work} first")
    with np.load(folder / name) as saved, np.load(folder / "perception.npz") as seen:
        m = len(seen["tokens"])
        if [str(t) for t in seen["tokens"]] != [str(t) for t in saved["tokens"][:m]]:
            raise SystemExit(f"{folder / 'perception.npz'}: its tokens are not the first {m} of {name}")
        if "dense_agent_states" not in seen.files:
            raise SystemExit(f"{folder / 'perception.npz'}: no dense head boxes (dense_agent_head=false?)")
        out = {key: saved[key][:m] for key in ("features", "epdms", "candidates", "tokens")}
        out.update({key: seen[key] for key in DENSE_KEYS})
    if tag:
        from bench.perception_files import same_box_velocities

        out["network_velocities"] = out["dense_agent_velocities"]
        out["dense_agent_velocities"] = same_box_velocities(folder / f"perception{tag}.npz", out)
    return out


def evaluate(work: Path, label: str, thresholds: Sequence[float], seeds: int, tag: str = "") -> Dict[str, Any]:
    import torch

    from pie_agent.candidate_scorer import fit_scorer

    train, test = _scored(work, label, "train", tag), _scored(work, label, "test", tag)
    columns = clearance_column_indices()
    rows = np.arange(len(test["epdms"]))
    result: Dict[str, Any] = {"benchmark": "clearance_threshold_probe", "work": str(work), "label": label,
                              "velocities": f"perception{tag}.npz", "train_scenes": len(train["epdms"]),
                              "test_scenes": len(test["epdms"]),
                              "thresholds": {}}
    for threshold in thresholds:
        sets = []
        for scored in (train, test):
            x = scored["features"].copy()
            new = clearance_columns(scored["candidates"], scored, threshold)
            if threshold == 0.5:  # the network's velocities must give the stored columns back
                check = new if not tag else clearance_columns(
                    scored["candidates"], dict(scored, dense_agent_velocities=scored["network_velocities"]), 0.5)
                if not np.allclose(x[..., columns], check, atol=1e-4):
                    raise SystemExit(f"{work}: the recomputed clearance columns at 0.5 differ from the stored ones "
                                     f"(max {np.abs(x[..., columns] - check).max():.3g}): another feature layout?")
            x[..., columns] = new
            sets.append(x.astype(np.float32))
        picks = []
        for seed in range(seeds):
            scorer = fit_scorer(sets[0], train["epdms"], seed=seed).scorer.eval()
            with torch.no_grad():
                chosen = scorer(torch.from_numpy(sets[1])).argmax(dim=-1).numpy()
            picks.append(round(100 * float(test["epdms"][rows, chosen].mean()), 2))
        result["thresholds"][f"{threshold:g}"] = {"test_epdms_per_seed": picks,
                                                  "test_epdms_mean": round(float(np.mean(picks)), 2)}
        print(f"threshold {threshold:g}: {picks} mean {np.mean(picks):.2f}", flush=True)
    return result


def main(argv: List[str] = None) -> int:
    from bench.perception_files import check_perception_arguments, decode_tag, perception_arguments

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder self_scoring.py has read")
    parser.add_argument("--label", default="t0", help="which inference's candidates (t<start>)")
    parser.add_argument("--thresholds", default="0.5,0.3,0.2", help="comma-separated box thresholds in (0, 1)")
    parser.add_argument("--fit-seeds", type=int, default=3)
    perception_arguments(parser, threshold=False, refine=False)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "clearance_threshold_probe.json"))
    args = parser.parse_args(argv)
    try:
        thresholds = [float(value) for value in args.thresholds.split(",")]
    except ValueError:
        raise SystemExit(f"--thresholds {args.thresholds!r}: not comma-separated numbers") from None
    if not all(0.0 < value < 1.0 for value in thresholds) or args.fit_seeds < 1:
        raise SystemExit(f"--thresholds {args.thresholds} must lie in (0, 1) and --fit-seeds {args.fit_seeds} >= 1")
    import torch

    torch.set_num_threads(args.threads)
    check_perception_arguments(args)

    result = evaluate(Path(args.work), args.label, thresholds, args.fit_seeds,
                      decode_tag(None, args.lidar_velocity_search))
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
