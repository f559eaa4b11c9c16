"""Does decoding the dense head by centre distance keep the vehicles its 3x3 max-pool merges? A probe on a checkpoint.

``bench/detection_visibility.py`` found that vehicles with another one 3-8 m away are found 55-58 % of the time
against 77 % alone: at 2 m cells two vehicles side by side in adjacent lanes sit in neighbouring cells, and the
3x3 max-pool keeps only the stronger peak. This script runs a learning-bench checkpoint's dense head once on the
validation logs of its own split and decodes the same heatmaps both ways - the max-pool, and
:func:`pie_agent.model.dense_agent_head.decode` with ``suppression_radius_m`` r (a cell is dropped when a stronger
cell's decoded centre lies within r) - reporting :class:`pie_agent.diagnostics.AgentDetection` (2 m, sigmoid >= 0.5)
for each. Nothing is retrained: the heatmaps are the checkpoint's.

    python bench/dense_decode_probe.py --work /work/learn25 --out bench/results/dense_decode_probe.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RADII = (1.0, 1.5, 2.0, 2.5, 3.0)  # m; 0 in the output is the max-pool


def main(argv: List[str] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="a bench/learning.py work folder with a dense_agent_head PIE")
    parser.add_argument("--checkpoint", default=None, help="default: the folder's last.ckpt")
    parser.add_argument("--radii", default=",".join(f"{r:g}" for r in RADII), help="suppression radii in m")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "dense_decode_probe.json"))
    args = parser.parse_args(argv)
    try:
        radii = [float(r) for r in args.radii.split(",")]
    except ValueError:
        raise SystemExit(f"--radii {args.radii!r}: comma-separated metres expected") from None
    if any(r <= 0 for r in radii):
        raise SystemExit(f"--radii {args.radii!r}: every radius must be > 0 (the max-pool is always reported)")
    import torch

    from bench.dense_head_probe import bev_features, trained_run
    from pie_agent.diagnostics import AgentDetection
    from pie_agent.model.dense_agent_head import decode

    torch.set_num_threads(args.threads)
    work = Path(args.work)
    checkpoint, model, _, val_data = trained_run(work, args.checkpoint, need_dense_head=True)
    features, targets = bev_features(model, val_data, desc="BEV features (validation logs)")
    head = model.dense_agent_head.eval()
    with torch.no_grad():
        trunk = head.shared(features.float())
        heatmap, regression = head.heatmap(trunk), head.regression(trunk)
    rows = {}
    for radius in [0.0] + radii:
        metric = AgentDetection(prefix="dense_")
        metric.update(decode(heatmap, regression, head.bev_radius, head.max_agents, suppression_radius_m=radius),
                      targets)
        rows[f"{radius:g}"] = metric.result()
        print(f"radius {radius:4g} m ({'max-pool' if radius == 0 else 'centre distance'}): recall "
              f"{rows[f'{radius:g}']['recall']}  precision {rows[f'{radius:g}']['precision']}", flush=True)
    result = {"benchmark": "dense_decode_probe", "work": str(work), "checkpoint": checkpoint,
              "val_samples": len(features), "by_suppression_radius_m": rows}
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
