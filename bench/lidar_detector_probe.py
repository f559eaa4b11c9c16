"""Does a detector of its own find the vehicles PIE's fused BEV feature lacks? A probe on a learning-bench folder.

``bench/dense_head_probe.py`` showed that PIE's dense vehicle head gets all it can out of the fused BEV feature
(~55 % validation recall) and that the vehicles it misses - half of them well seen by the LiDAR - are not in that
feature. This script trains :class:`pie_agent.model.lidar_detector.LidarDetector` (the same CenterPoint-style head
on a small trunk of its own, fed only the LiDAR histograms of the PIE feature cache: the current sweep, and the
earlier one when the cache holds it) on the training logs of the run's own split for ``--epochs`` epochs (AdamW,
cosine lr, the dense head's loss) and reports, after every epoch, recall and precision on the validation logs
(:class:`pie_agent.diagnostics.AgentDetection`, 2 m, sigmoid >= 0.5) and on as many training samples, beside the
checkpoint's own dense head on the same validation samples. If it climbs well above the joint head, a LiDAR-only
detection path is the lever for the re-ranker's clearance and self-scoring inputs.

    python bench/lidar_detector_probe.py --work /work/learn25 --epochs 10 --out bench/results/lidar_detector_probe.json
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Tuple

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET_KEYS = ("agent_states", "agent_labels", "agent_velocities")


def lidar_inputs(dataset, keys: Tuple[str, ...], desc: str) -> Tuple[Any, Dict[str, Any]]:
    """(N, len(keys), R, R) float16 histograms (values k / 5: exact in float16) of ``dataset`` in order, and the
    dense loss's targets stacked. KeyError naming the key when a cached sample lacks one."""
    import torch
    from tqdm import tqdm

    inputs, targets = [], {key: [] for key in TARGET_KEYS}
    for index in tqdm(range(len(dataset)), desc=desc, unit="sample"):
        features, target = dataset[index]
        missing = [key for key in keys if key not in features]
        if missing:
            raise KeyError(f"{desc}: cached sample {index} has no {missing} (features: {sorted(features)})")
        inputs.append(torch.cat([features[key] for key in keys]).half())
        for key in TARGET_KEYS:
            targets[key].append(target[key])
    return torch.stack(inputs), {key: torch.stack(value) for key, value in targets.items()}


def scene_band_inputs(work: Path, tokens, bands, resolution: int, radius: float, desc: str):
    """(N, bands - 1, R, R) float16 :func:`pie_agent.features.lidar_band_histograms` of the current sweep of each
    training-split token, read from the work folder's world (the cache keeps one band only)."""
    import torch
    from tqdm import tqdm

    from bench.detection_visibility import lidar_loader
    from pie_agent.features import lidar_band_histograms

    loader = lidar_loader(work, "train")
    stacked = []
    for token in tqdm(tokens, desc=desc, unit="scene"):
        cloud = loader.get_agent_input_from_token(token).lidars[-1].lidar_pc
        if cloud is None:
            raise SystemExit(f"{token}: the current frame has no lidar_pc")
        stacked.append(torch.from_numpy(lidar_band_histograms(cloud, resolution, radius, bands)).half())
    return torch.stack(stacked)


def joint_head_detection(model, dataset, batch_size: int = 8) -> Dict[str, Any]:
    """The trained PIE's own dense head (:class:`AgentDetection`, prefix ``dense_``) on ``dataset``."""
    import torch
    from torch.utils.data import DataLoader

    from pie_agent.diagnostics import AgentDetection

    metric = AgentDetection(prefix="dense_")
    with torch.no_grad():
        for features, target in DataLoader(dataset, batch_size=batch_size):
            metric.update(model(features), target)
    return metric.result()


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder with a trained PIE")
    parser.add_argument("--checkpoint", default=None, help="default: the folder's last.ckpt")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--width", type=int, default=32, help="the detector's trunk width (PIE small's BEV feature: 32)")
    parser.add_argument("--blocks", type=int, default=3, help="residual blocks after the stride-4 stem")
    parser.add_argument("--current-only", action="store_true", help="only the current sweep, not the earlier one")
    parser.add_argument("--bands", default=None,
                        help="height band edges in m, e.g. 0.2,2.5,100: one histogram per band of the current sweep, "
                             "read from the world (default: the cache's histograms)")
    parser.add_argument("--train-samples", type=int, default=0, help="only this many training samples (0: all)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "lidar_detector_probe.json"))
    args = parser.parse_args(argv)
    if args.epochs < 1 or args.lr <= 0 or args.train_samples < 0:
        raise SystemExit(f"--epochs {args.epochs} must be >= 1, --lr {args.lr} > 0, --train-samples >= 0")
    bands = None
    if args.bands:
        try:
            bands = [float(edge) for edge in args.bands.split(",")]
        except ValueError:
            raise SystemExit(f"--bands {args.bands!r}: comma-separated heights in m expected") from None
        if len(bands) < 2 or any(high <= low for low, high in zip(bands[:-1], bands[1:])):
            raise SystemExit(f"--bands {args.bands!r}: at least two strictly increasing edges expected")
    import torch

    from bench.dense_head_probe import train_head, trained_run
    from pie_agent.features import PREVIOUS_LIDAR_KEY
    from pie_agent.model.lidar_detector import LidarDetector

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    work = Path(args.work)
    checkpoint, model, train_data, val_data = trained_run(work, args.checkpoint, args.train_samples)
    c = model.config
    keys = ("lidar_feature",) if args.current_only or not c.earlier_lidar_frames_back else \
        ("lidar_feature", PREVIOUS_LIDAR_KEY)
    train = lidar_inputs(train_data, keys, "LiDAR (training logs)")
    val = lidar_inputs(val_data, keys, "LiDAR (validation logs)")
    if bands:  # the same samples and targets, inputs from the sweeps by height band
        keys = tuple(f"band_{low:g}_{high:g}m" for low, high in zip(bands[:-1], bands[1:]))
        train_tokens = [train_data.dataset.tokens[i] for i in train_data.indices] if args.train_samples \
            else train_data.tokens
        train = (scene_band_inputs(work, train_tokens, bands, c.lidar_resolution, c.bev_radius,
                                   "bands (training logs)"), train[1])
        val = (scene_band_inputs(work, val_data.tokens, bands, c.lidar_resolution, c.bev_radius,
                                 "bands (validation logs)"), val[1])
    detector = LidarDetector(len(keys), c.bev_radius, c.num_bounding_boxes, width=args.width, blocks=args.blocks)
    result = {"benchmark": "lidar_detector_probe",
              "machine": {"python": platform.python_version(), "processor": platform.processor(),
                          "torch_threads": args.threads},
              "work": str(work), "checkpoint": checkpoint, "inputs": list(keys), "epochs": args.epochs,
              "lr": args.lr, "width": args.width, "blocks": args.blocks,
              "parameters": sum(p.numel() for p in detector.parameters()),
              "train_samples": len(train[0]), "val_samples": len(val[0]), "input_shape": list(train[0].shape[1:]),
              "joint_run_val": joint_head_detection(model, val_data) if c.dense_agent_head else None}
    started = time.perf_counter()
    result["detector"] = train_head(detector, train, val, args.epochs, args.lr, c.bev_radius, args.seed)
    result["training_s"] = round(time.perf_counter() - started, 1)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    joint = (result["joint_run_val"] or {}).get("recall")
    best = max(result["detector"][1:], key=lambda row: row["recall"] or 0.0)
    print(f"joint dense head recall {joint}  LiDAR detector best recall {best['recall']} (epoch {best['epoch']}, "
          f"precision {best['precision']})  -> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
