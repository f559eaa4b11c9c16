"""PDM scorer throughput on the official reference caches: (scene, trajectory) pairs per second, single process.

Scores every pair of ``shared/navsim_reference/v2`` (and v1) twice -- one ``pdm_score`` call per pair (what the
official per-call timing measures) and one ``pdm_score_batch`` call per scene -- checks the numbers against the
official ones, and splits the time into simulation, geometry and metrics. Loading/unpickling and the per-scene
context (STRtrees, log replay) are timed separately, like the official timing excludes the unpickling.
Writes ``bench/results/scorer_throughput.json``.

    OMP_NUM_THREADS=1 python bench/scorer_throughput.py [--shared ../shared] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from navsim_ext.pdm import load_metric_cache, pdm_score, pdm_score_batch  # noqa: E402
from navsim_ext.pdm.context import build_context  # noqa: E402

V2_KEYS = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
           "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
           "history_comfort", "multiplicative_metrics_prod", "pdm_score")
V1_KEYS = ("no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound",
           "comfort", "driving_direction_compliance", "score")


def _bench_version(root: str, version: str, repeats: int) -> dict:
    expected = json.load(open(os.path.join(root, version, "expected.json")))
    per_pair, per_pair_by_type, per_pair_cpu = [], {0: [], 1: []}, []
    batch_per_pair, load_s, context_s = [], [], []
    split = {"simulation": 0.0, "geometry": 0.0, "metrics": 0.0}
    single_split = dict(split)
    mismatches, pairs = 0, 0
    keys = V2_KEYS if version == "v2" else V1_KEYS
    for token, scene in tqdm(expected["scenes"].items(), desc=f"{version} scenes"):
        start = time.perf_counter()
        cache = load_metric_cache(os.path.join(root, version, scene["cache_file"]))
        load_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        build_context(cache)
        context_s.append(time.perf_counter() - start)
        poses = np.load(os.path.join(root, "v2", "trajectories", f"{token}.npz"))["poses"]
        result_key = "result" if version == "v2" else "result_v1"
        for cand, traj in zip(scene["candidates"], poses):
            times, cpu = [], []
            for _ in range(repeats):
                stage: dict = {}
                start, start_cpu = time.perf_counter(), time.process_time()
                row = pdm_score(cache, traj, version=version, timings=stage)
                times.append(time.perf_counter() - start)
                cpu.append(time.process_time() - start_cpu)
            per_pair_cpu.append(statistics.median(cpu))
            for name in single_split:
                single_split[name] += stage.get(name, 0.0)
            median = statistics.median(times)
            per_pair.append(median)
            per_pair_by_type[int(scene.get("scene_type", 0))].append(median)
            pairs += 1
            mismatches += any(abs(row[k] - cand[result_key][k]) > 1e-6 for k in keys)
        times = []
        for _ in range(repeats):
            stage: dict = {}
            start = time.perf_counter()
            pdm_score_batch(cache, poses, version=version, timings=stage)
            times.append(time.perf_counter() - start)
        for name in split:
            split[name] += stage.get(name, 0.0)
        batch_per_pair.append(statistics.median(times) / len(poses))
    total = sum(split.values())
    official = expected.get("timing", {})
    out = {
        "pairs": pairs, "mismatching_pairs": mismatches,
        "per_call_ms_median": 1e3 * statistics.median(per_pair),
        "per_call_ms_median_original": 1e3 * statistics.median(per_pair_by_type[0]) if per_pair_by_type[0] else None,
        "per_call_ms_median_synthetic": 1e3 * statistics.median(per_pair_by_type[1]) if per_pair_by_type[1] else None,
        "pairs_per_s_single_calls": 1.0 / statistics.mean(per_pair),
        "per_call_cpu_ms_median": 1e3 * statistics.median(per_pair_cpu),  # process CPU time: less load-sensitive
        "batch_per_pair_ms_median": 1e3 * statistics.median(batch_per_pair),
        "pairs_per_s_batched": 1.0 / statistics.mean(batch_per_pair),
        "batch_time_split": {k: v / total for k, v in split.items()},
        "single_call_time_split": {k: v / sum(single_split.values()) for k, v in single_split.items()},
        "load_ms_median": 1e3 * statistics.median(load_s),
        "scene_context_ms_median": 1e3 * statistics.median(context_s),
        "official_timing": official,
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    here = os.path.dirname(os.path.abspath(__file__))
    parser.add_argument("--shared", default=os.path.join(here, "..", "..", "shared"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--versions", default="v2,v1")
    args = parser.parse_args()
    root = os.path.join(args.shared, "navsim_reference")
    result = {"machine": {"nproc": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                          "processor": platform.processor(),
                          "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
              "official_reference_ms": {"v2_per_call_median": 65.3, "v2_original": 67.3, "v2_synthetic": 39.9,
                                        "v1_per_call_median": 27.1},
              "repeats": args.repeats}
    for version in args.versions.split(","):
        result[version] = _bench_version(root, version, args.repeats)
        r = result[version]
        print(f"{version}: {r['pairs']} pairs, {r['mismatching_pairs']} mismatching; per call median "
              f"{r['per_call_ms_median']:.2f} ms (CPU {r['per_call_cpu_ms_median']:.2f} ms) (ORIGINAL {r['per_call_ms_median_original']}, SYNTHETIC "
              f"{r['per_call_ms_median_synthetic']}); batched {r['batch_per_pair_ms_median']:.2f} ms/pair; "
              f"split (batched) {r['batch_time_split']}, (single calls) {r['single_call_time_split']}")
    os.makedirs(os.path.join(here, "results"), exist_ok=True)
    with open(os.path.join(here, "results", "scorer_throughput.json"), "w") as handle:
        json.dump(result, handle, indent=2)


if __name__ == "__main__":
    main()
