"""Scoring at scale: tokens/s over a ~1,000-token synthetic split with 1 and 2 workers, cache build time, memory.

    python bench/scoring_scale.py [--scenes 134] [--out /tmp/scoring_scale] [--keep]

Steps: generate a synthetic world without sensors (2 scenes per log -> 15 overlapping tokens per log), build its
v2 metric caches (sequentially: seconds per token), then score the constant-velocity agent with the process pool
at 1 and 2 workers (each in a fresh subprocess, so ``ru_maxrss`` of its children is the peak RSS of one worker).
Writes bench/results/scoring_scale.json. Numbers depend on the machine and on other load; the JSON says which.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULT = os.path.join(HERE, "results", "scoring_scale.json")
AGENT = {"_target_": "navsim_ext.agents.constant_velocity_agent.ConstantVelocityAgent"}
SCENE_FILTER = {"_target_": "navsim_ext.compat.SceneFilter", "frame_interval": 1}


def _split(world: str):
    from navsim_ext.evaluation import SceneSplit

    return SceneSplit(os.path.join(world, "navsim_logs", "synthetic"), dict(SCENE_FILTER))


def score_once(world: str, cache: str, out: str, workers: int) -> dict:
    """One scoring run in this process (called in a fresh subprocess by main)."""
    from navsim_ext.evaluation import AgentSource, run_evaluation

    os.environ["NUPLAN_MAPS_ROOT"] = os.path.join(world, "maps")
    split = _split(world)
    start = time.perf_counter()
    result = run_evaluation(AgentSource(AGENT, split), cache, out, worker="process", num_workers=workers,
                            resume=False, show_progress=False)
    seconds = time.perf_counter() - start
    children_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"workers": workers, "tokens": result.summary["num_tokens"], "failed": result.summary["num_failed"],
            "seconds": seconds, "tokens_per_s": result.summary["num_tokens"] / seconds,
            "peak_rss_per_worker_mb": children_kb / 1024.0, "score": result.summary["score"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=134, help="generator scenes (2 per log, 15 tokens per log)")
    parser.add_argument("--out", default="/tmp/scoring_scale")
    parser.add_argument("--keep", action="store_true", help="reuse an existing world / caches in --out")
    parser.add_argument("--repeats", type=int, default=2, help="scoring runs per worker count (best is reported)")
    parser.add_argument("--inner", nargs=4, metavar=("WORLD", "CACHE", "OUT", "WORKERS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inner:
        world, cache, out, workers = args.inner
        print(json.dumps(score_once(world, cache, out, int(workers))))
        return

    from navsim_ext.pdm.caching import cache_split
    from navsim_ext.synthetic.generator import GeneratorConfig, generate

    world, cache = os.path.join(args.out, "world"), os.path.join(args.out, "metric_cache")
    if not args.keep and os.path.isdir(args.out):
        shutil.rmtree(args.out)
    generate_s = None  # None: an existing world was reused (--keep)
    if not os.path.isdir(world):
        start = time.perf_counter()
        generate(GeneratorConfig(out_dir=world, num_scenes=args.scenes, seed=11, cameras=False, lidar=False,
                                 scenes_per_log=2), workers=2, progress=True)
        generate_s = time.perf_counter() - start
    os.environ["NUPLAN_MAPS_ROOT"] = os.path.join(world, "maps")
    start = time.perf_counter()
    caching = cache_split(_split(world), cache, worker="sequential", force=not args.keep)
    cache_s = time.perf_counter() - start
    tokens = caching["built"] + caching["kept"]
    if not caching["built"]:  # kept caches: time a rebuild of the first three logs instead
        from navsim_ext.evaluation import SceneSplit

        first_logs = sorted(_split(world).tokens_per_log())[:3]
        probe = SceneSplit(_split(world).navsim_log_path, dict(SCENE_FILTER, log_names=first_logs))
        start = time.perf_counter()
        probe_summary = cache_split(probe, os.path.join(args.out, "cache_probe"), worker="sequential", force=True,
                                    show_progress=False)
        cache_s, caching = time.perf_counter() - start, dict(caching, built=probe_summary["built"])
    runs = []
    for _ in range(args.repeats):
        for workers in (1, 2):  # alternate, so a burst of load from elsewhere hits both
            command = [sys.executable, __file__, "--inner", world, cache,
                       os.path.join(args.out, f"score_{workers}"), str(workers)]
            output = subprocess.run(command, check=True, capture_output=True, text=True, env=dict(os.environ)).stdout
            runs.append(dict(json.loads(output.strip().splitlines()[-1]), load_average_1min=os.getloadavg()[0]))
            print(runs[-1])
    one = max((r for r in runs if r["workers"] == 1), key=lambda r: r["tokens_per_s"])
    two = max((r for r in runs if r["workers"] == 2), key=lambda r: r["tokens_per_s"])
    result = {
        "what": "run_evaluation(constant-velocity agent, v2 one-stage) over a synthetic split, process pool",
        "tokens": tokens,
        "cache_build_s_per_token": cache_s / max(caching["built"], 1),
        "cache_failed": len(caching["failed"]),
        "generate_world_s": generate_s,
        "best_1_worker_tokens_per_s": one["tokens_per_s"],
        "best_2_workers_tokens_per_s": two["tokens_per_s"],
        "runs": runs,
        "speedup_2_workers": two["tokens_per_s"] / one["tokens_per_s"],
        "scaling_efficiency_2_workers": two["tokens_per_s"] / (2 * one["tokens_per_s"]),
        "machine": {"nproc": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "note": "wall-clock on a shared machine; pool start-up (spawn + imports) is included in seconds",
    }
    os.makedirs(os.path.dirname(RESULT), exist_ok=True)
    with open(RESULT, "w") as handle:
        json.dump(result, handle, indent=2)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
