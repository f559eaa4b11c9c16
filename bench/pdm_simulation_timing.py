"""Time the PDM pseudo-simulation (resampling + LQR/bicycle rollout) per call, for several batch sizes.

Uses the official simulator inputs of shared/navsim_reference/v2/debug (falls back to random-walk references).
Prints a table and writes bench/results/pdm_simulation_timing.json.

    python bench/pdm_simulation_timing.py [--repeats 30]
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from navsim_ext.pdm.simulator import simulate  # noqa: E402
from navsim_ext.pdm.trajectory import proposal_states_from_relative_poses  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
DEBUG_DIR = os.path.join(HERE, "..", "..", "shared", "navsim_reference", "v2", "debug")


def _inputs():
    files = sorted(glob.glob(os.path.join(DEBUG_DIR, "*.npz")))
    if files:
        rows = []
        for path in files:
            data = np.load(path)
            rows += [data[key] for key in data.files if key.endswith("_interpolated_prediction")]
        return np.stack(rows), "official debug inputs"
    rng = np.random.default_rng(0)
    return np.cumsum(rng.normal(scale=[0.8, 0.3, 0.03], size=(340, 41, 3)), axis=1), "random walks"


def _median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 3, 15, 64, 300])
    args = parser.parse_args()
    inputs, source = _inputs()
    initial = inputs[0, 0].copy()
    results = []
    for size in tqdm(args.sizes, desc="batch sizes"):
        batch = inputs[np.arange(size) % len(inputs)]
        row = {"proposals": size}
        for method in ("auto", "python", "numpy"):
            if method == "python" and size > 64:
                continue
            row[f"simulate_{method}_ms"] = _median_ms(lambda: simulate(initial, batch, method=method), args.repeats)
        results.append(row)
    poses = np.random.default_rng(1).normal(size=(3, 8, 3))
    resample_ms = _median_ms(lambda: proposal_states_from_relative_poses(initial, poses), args.repeats)
    for row in results:
        print("  ".join(f"{key}={value:.3f}" if isinstance(value, float) else f"{key}={value}"
                        for key, value in row.items()))
    print(f"resample 3 proposals (8 poses -> 41 states): {resample_ms:.3f} ms")
    out = {"source": source, "repeats": args.repeats, "machine": {"platform": platform.platform(),
           "nproc": os.cpu_count()}, "simulate": results, "resample_3_proposals_ms": resample_ms}
    os.makedirs(os.path.join(HERE, "results"), exist_ok=True)
    with open(os.path.join(HERE, "results", "pdm_simulation_timing.json"), "w") as handle:
        json.dump(out, handle, indent=2)


if __name__ == "__main__":
    main()
